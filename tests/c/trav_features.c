/* trav_features: the trav C ABI used as firmware would use it.
 *
 * No malloc: the workspace, the scan and the features are static arrays sized at compile
 * time; trav_workspace_size() checks at start-up that the workspace is big enough.
 *
 *   trav_features SCAN.bin [FEATURES.f32]
 *
 * reads a KITTI / SemanticKITTI / RELLIS-3D .bin scan (N x 4 little-endian float32
 * x, y, z, intensity), runs trav_engine_features() on it in place (16-byte records), prints
 * the run statistics and the share of used points with n_z > 0.9, and, given a second
 * argument, writes the N x 2 float32 features (n_z, Z; NaN rows for dropped points) there as
 * raw little-endian bytes. Exit status 0 on success. */
#include <math.h>
#include <stdalign.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "example_io.h"
#include "trav.h"

#define MAX_POINTS 200000u
/* Checked against trav_workspace_size() at start-up. TRAV_CAPACITY_FEATURES_ONLY leaves the
 * network's buffers out: 35,095,680 bytes for 200,000 points instead of 702,952,960. */
#define WORKSPACE_BYTES (40u * 1024u * 1024u)

static alignas(TRAV_WORKSPACE_ALIGN) unsigned char workspace[WORKSPACE_BYTES];
static float scan[MAX_POINTS * 4u];
static float features[MAX_POINTS * 2u];

int main(int argc, char **argv) {
    if (argc < 2 || argc > 3) {
        fprintf(stderr, "usage: %s SCAN.bin [FEATURES.f32]\n", argv[0]);
        return 2;
    }
    if (example_abi_ok("trav_features") != 0) {
        return 1;
    }

    size_t n = 0;
    if (example_read_bin("trav_features", argv[1], scan, MAX_POINTS, &n) != 0) {
        return 1;
    }

    const trav_capacities caps = {.max_points = MAX_POINTS,
                                  .max_cells = MAX_POINTS,
                                  .max_voxels = MAX_POINTS,
                                  .flags = TRAV_CAPACITY_FEATURES_ONLY};
    size_t need = trav_workspace_size(&caps);
    if (need == 0 || need > sizeof workspace) {
        fprintf(stderr, "trav_features: workspace of %zu bytes, %zu needed\n", sizeof workspace,
                need);
        return 1;
    }
    trav_settings settings = trav_settings_default();
    trav_engine *engine = NULL;
    trav_status st = trav_engine_init(workspace, sizeof workspace, &caps, &settings, &engine);
    if (st != TRAV_STATUS_OK) {
        return example_fail("trav_features", "trav_engine_init", st);
    }

    const trav_points points = {.data = scan,
                                .count = n,
                                .point_step = 4u * sizeof(float),
                                .x_offset = 0,
                                .y_offset = sizeof(float),
                                .z_offset = 2u * sizeof(float)};
    trav_run_stats stats;
    memset(&stats, 0, sizeof stats);
    st = trav_engine_features(engine, &points, features, 2u * n, &stats);
    if (st != TRAV_STATUS_OK) {
        return example_fail("trav_features", "trav_engine_features", st);
    }

    size_t up = 0, used = 0;
    for (size_t i = 0; i < n; i++) {
        float nz = features[2u * i];
        if (!isnan(nz)) {
            used++;
            up += nz > 0.9f;
        }
    }
    if (used != stats.points_used) {
        fprintf(stderr, "trav_features: %zu points with features, %u used\n", used,
                (unsigned)stats.points_used);
        return 1;
    }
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
    printf("share_nz_above_0.9   %.4f\n", used ? (double)up / (double)used : 0.0);

    if (argc == 3) {
        FILE *o = fopen(argv[2], "wb");
        if (o == NULL) {
            perror(argv[2]);
            return 1;
        }
        size_t w = fwrite(features, sizeof features[0], 2u * n, o);
        if (fclose(o) != 0 || w != 2u * n) {
            fprintf(stderr, "trav_features: writing %s failed\n", argv[2]);
            return 1;
        }
    }
    return 0;
}
