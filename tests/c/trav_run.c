/* trav_run: the whole trav engine (preprocessing + the compiled-in int8 network) from C, as
 * firmware would use it.
 *
 * No malloc: the workspace, the scan and the outputs are static arrays sized at compile time
 * for a KITTI scan; trav_workspace_size_levels() checks at start-up that the workspace is big
 * enough for the capacities chosen: max_points = max_cells = the scan's point count, and the
 * voxels of each level as `trav capacity --headroom 25` recommends for the bundled HDL-64
 * scans at 0.2 m (docs/MEMORY.md), capped at the point count.
 *
 *   trav_run SCAN.bin [LABELS.u8]
 *
 * reads a KITTI / SemanticKITTI / RELLIS-3D .bin scan (N x 4 little-endian float32
 * x, y, z, intensity), prints the model, the run statistics and the traversable share of the
 * used points, and, given a second argument, writes the N labels (1 traversable, 0 not, 255
 * dropped) there as raw bytes. Exit status 0 on success. */
#include <stdalign.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "example_io.h"
#include "trav.h"

#define MAX_POINTS 130000u
/* Voxels per level (strides 1..16) for an HDL-64 at 0.2 m with 25 % headroom. */
static const uint32_t LEVEL_VOXELS[TRAV_LEVELS] = {36883u, 15797u, 6033u, 2097u, 634u};
/* Checked against trav_workspace_size_levels() at start-up (before issue 13: 464 MiB, every
 * level sized for every point; 56 MiB before the preprocessing shared the kernel-map words). */
#define WORKSPACE_BYTES (44u * 1024u * 1024u)

static alignas(TRAV_WORKSPACE_ALIGN) unsigned char workspace[WORKSPACE_BYTES];
static float scan[MAX_POINTS * 4u];
static uint8_t probs[MAX_POINTS];
static uint8_t labels[MAX_POINTS];
/* The planner's occupancy grid: 460 x 460 cells of 0.2 m around the sensor. */
static int8_t grid[460u * 460u];

int main(int argc, char **argv) {
    if (argc < 2 || argc > 3) {
        fprintf(stderr, "usage: %s SCAN.bin [LABELS.u8]\n", argv[0]);
        return 2;
    }
    if (example_abi_ok("trav_run") != 0) {
        return 1;
    }

    trav_model_info info;
    trav_status st = trav_model_info_get(&info);
    if (st != TRAV_STATUS_OK) {
        return example_fail("trav_run", "trav_model_info_get", st);
    }

    size_t n = 0;
    if (example_read_bin("trav_run", argv[1], scan, MAX_POINTS, &n) != 0) {
        return 1;
    }
    if (n == 0) {
        fprintf(stderr, "trav_run: %s: an empty scan\n", argv[1]);
        return 1;
    }

    uint32_t v[TRAV_LEVELS];
    for (size_t l = 0; l < TRAV_LEVELS; l++) {
        v[l] = LEVEL_VOXELS[l] < (uint32_t)n ? LEVEL_VOXELS[l] : (uint32_t)n;
    }
    const trav_capacities caps = {
        .max_points = (uint32_t)n, .max_cells = (uint32_t)n, .max_voxels = v[0]};
    const trav_level_capacities levels = {.max_voxels = {v[1], v[2], v[3], v[4]}};
    size_t need = trav_workspace_size_levels(&caps, &levels);
    if (need == 0 || need > sizeof workspace) {
        fprintf(stderr, "trav_run: workspace of %zu bytes, %zu needed\n", sizeof workspace,
                need);
        return 1;
    }
    trav_settings settings = trav_settings_default();
    trav_engine *engine = NULL;
    st = trav_engine_init_levels(workspace, need, &caps, &levels, &settings, &engine);
    if (st != TRAV_STATUS_OK) {
        return example_fail("trav_run", "trav_engine_init", st);
    }

    const trav_points points = {.data = scan,
                                .count = n,
                                .point_step = 4u * sizeof(float),
                                .x_offset = 0,
                                .y_offset = sizeof(float),
                                .z_offset = 2u * sizeof(float)};
    trav_run_stats stats;
    memset(&stats, 0, sizeof stats);
    st = trav_engine_run(engine, &points, probs, n, labels, n, &stats);
    if (st == TRAV_STATUS_ERR_CAPACITY) {
        trav_overflow o;
        if (trav_engine_last_overflow(engine, &o) == TRAV_STATUS_OK) {
            static const char *const what[] = {"nothing", "points", "cells", "voxels", "hash table"};
            fprintf(stderr, "trav_run: the scan overflows the %s capacity (level %u): %u\n",
                    o.what < 5u ? what[o.what] : "?", (unsigned)o.level, (unsigned)o.capacity);
        }
    }
    if (st != TRAV_STATUS_OK) {
        return example_fail("trav_run", "trav_engine_run", st);
    }
    /* The dry run (ABI 2.5): the same counts without the network. */
    trav_run_stats dry;
    memset(&dry, 0xff, sizeof dry);
    st = trav_engine_geometry(engine, &points, &dry);
    if (st != TRAV_STATUS_OK) {
        return example_fail("trav_run", "trav_engine_geometry", st);
    }
    if (dry.points_used != stats.points_used || dry.cells != stats.cells ||
        memcmp(dry.voxels, stats.voxels, sizeof dry.voxels) != 0 ||
        dry.points_traversable != 0u || dry.isa != 0u) {
        fprintf(stderr, "trav_run: trav_engine_geometry's statistics differ from the run's\n");
        return 1;
    }

    size_t used = 0, trav = 0;
    for (size_t i = 0; i < n; i++) {
        if (labels[i] != 255u) {
            used++;
            trav += labels[i] == 1u;
            if (labels[i] != (probs[i] >= (uint8_t)info.threshold_u8)) {
                fprintf(stderr, "trav_run: point %zu: label %u, probability %u\n", i,
                        (unsigned)labels[i], (unsigned)probs[i]);
                return 1;
            }
        }
    }
    if (used != stats.points_used || trav != stats.points_traversable) {
        fprintf(stderr, "trav_run: %zu labelled / %zu traversable, stats say %u / %u\n", used,
                trav, (unsigned)stats.points_used, (unsigned)stats.points_traversable);
        return 1;
    }
    printf("model                %s (%s), voxel %.3f m, threshold %.4f (u8 %u)\n", info.name,
           info.architecture, info.voxel_size, info.threshold, (unsigned)info.threshold_u8);
    printf("weights              %llu bytes, fnv1a64 %016llx\n",
           (unsigned long long)info.weight_bytes, (unsigned long long)info.weights_fnv1a64);
    printf("scan                 %s\n", argv[1]);
    printf("workspace            %zu of %zu bytes\n", need, sizeof workspace);
    printf("points_in            %u\n", (unsigned)stats.points_in);
    printf("points_used          %u\n", (unsigned)stats.points_used);
    printf("dropped_non_finite   %u\n", (unsigned)stats.dropped_non_finite);
    printf("dropped_no_return    %u\n", (unsigned)stats.dropped_no_return);
    printf("dropped_outside_crop %u\n", (unsigned)stats.dropped_outside_crop);
    printf("cells                %u\n", (unsigned)stats.cells);
    printf("degenerate_cells     %u\n", (unsigned)stats.degenerate_cells);
    printf("voxels               %u %u %u %u %u\n", (unsigned)stats.voxels[0],
           (unsigned)stats.voxels[1], (unsigned)stats.voxels[2], (unsigned)stats.voxels[3],
           (unsigned)stats.voxels[4]);
    static const char *const isa_names[] = {"-",    "portable", "avx2",     "avx-vnni",
                                            "avx512-vnni", "neon", "neon-dot", "neon-i8mm"};
    printf("isa                  %s (auto picks %s on this CPU)\n",
           stats.isa <= TRAV_ISA_MAX ? isa_names[stats.isa] : "?",
           info.isa <= TRAV_ISA_MAX ? isa_names[info.isa] : "?");
    printf("threshold_applied    %.4f\n", (double)stats.threshold);
    printf("points_traversable   %u\n", (unsigned)stats.points_traversable);
    printf("traversable_share    %.4f\n", used ? (double)trav / (double)used : 0.0);

    /* The occupancy grid a planner reads (nav_msgs/OccupancyGrid values). */
    const trav_grid_settings gs = trav_grid_settings_default();
    trav_grid_stats gst;
    st = trav_occupancy_grid(&points, probs, labels, &gs, grid, sizeof grid, &gst);
    if (st != TRAV_STATUS_OK) {
        return example_fail("trav_run", "trav_occupancy_grid", st);
    }
    size_t occupied = 0, free_cells = 0;
    for (size_t c = 0; c < sizeof grid; c++) {
        occupied += grid[c] >= 65;
        free_cells += grid[c] >= 0 && grid[c] <= 25;
    }
    if (gst.used + gst.dropped + gst.above + gst.outside != stats.points_in) {
        fprintf(stderr, "trav_run: grid counts do not add up to the scan\n");
        return 1;
    }
    printf("grid                 %u x %u at %.2f m: %u known, %zu free, %zu occupied cells\n",
           (unsigned)gs.width, (unsigned)gs.height, (double)gs.resolution,
           (unsigned)gst.known_cells, free_cells, occupied);

    if (argc == 3) {
        FILE *o = fopen(argv[2], "wb");
        if (o == NULL) {
            perror(argv[2]);
            return 1;
        }
        size_t w = fwrite(labels, 1, n, o);
        if (fclose(o) != 0 || w != n) {
            fprintf(stderr, "trav_run: writing %s failed\n", argv[2]);
            return 1;
        }
    }
    return 0;
}
