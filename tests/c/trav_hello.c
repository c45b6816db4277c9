/* trav_hello: the smallest complete use of the installed trav C library, built by
 * `scripts/package.sh PREFIX --check` with nothing but the prefix:
 *
 *   cc trav_hello.c $(pkg-config --cflags --libs trav-static) -o trav_hello
 *
 * No malloc and no input file: a synthetic scene (a flat floor 1.73 m below the sensor, as on
 * a KITTI car, and a 2 m x 2 m wall standing on it 3 m ahead) in static arrays, the
 * PointCloud2-style point layout (x, y, z, intensity), one engine run and the occupancy grid.
 * Prints what it found; exits non-zero when a call fails or the outputs are inconsistent. */
#include <stdalign.h>
#include <stdint.h>
#include <stdio.h>

#include <trav.h>

#define FLOOR_SIDE 120u /* 12 m x 12 m at 0.1 m */
#define WALL_SIDE 20u   /* 2 m x 2 m at 0.1 m */
#define N_FLOOR (FLOOR_SIDE * FLOOR_SIDE)
#define N_POINTS (N_FLOOR + WALL_SIDE * WALL_SIDE)
#define WORKSPACE_BYTES (96u * 1024u * 1024u) /* checked against trav_workspace_size() */
#define GRID_CELLS 460u

static alignas(TRAV_WORKSPACE_ALIGN) unsigned char workspace[WORKSPACE_BYTES];
static float cloud[N_POINTS][4];
static uint8_t probs[N_POINTS];
static uint8_t labels[N_POINTS];
static int8_t grid[GRID_CELLS * GRID_CELLS];

static int fail(const char *what, trav_status st) {
    fprintf(stderr, "trav_hello: %s: %s (%d)\n", what, trav_status_str(st), (int)st);
    return 1;
}

int main(void) {
    if ((trav_abi_version() >> 16) != (TRAV_ABI_VERSION >> 16)) {
        fprintf(stderr, "trav_hello: library ABI 0x%08x, header 0x%08x\n",
                (unsigned)trav_abi_version(), (unsigned)TRAV_ABI_VERSION);
        return 1;
    }
    size_t n = 0;
    for (unsigned i = 0; i < FLOOR_SIDE; i++) {
        for (unsigned j = 0; j < FLOOR_SIDE; j++, n++) {
            cloud[n][0] = -6.0f + 0.1f * (float)i + 0.05f;
            cloud[n][1] = -6.0f + 0.1f * (float)j + 0.05f;
            cloud[n][2] = -1.73f;
            cloud[n][3] = 0.3f;
        }
    }
    for (unsigned i = 0; i < WALL_SIDE; i++) {
        for (unsigned k = 0; k < WALL_SIDE; k++, n++) {
            cloud[n][0] = 3.0f;
            cloud[n][1] = -1.0f + 0.1f * (float)i + 0.05f;
            cloud[n][2] = -1.73f + 0.1f * (float)(k + 1);
            cloud[n][3] = 0.6f;
        }
    }

    const trav_capacities caps = {.max_points = N_POINTS, .max_cells = N_POINTS,
                                  .max_voxels = N_POINTS};
    size_t need = trav_workspace_size(&caps);
    if (need == 0 || need > sizeof workspace) {
        fprintf(stderr, "trav_hello: workspace of %zu bytes, %zu needed\n", sizeof workspace,
                need);
        return 1;
    }
    trav_settings settings = trav_settings_default();
    trav_engine *engine = NULL;
    trav_status st = trav_engine_init(workspace, need, &caps, &settings, &engine);
    if (st != TRAV_STATUS_OK) {
        return fail("trav_engine_init", st);
    }
    const trav_points points = {.data = cloud, .count = n, .point_step = sizeof cloud[0],
                                .x_offset = 0, .y_offset = 4, .z_offset = 8};
    trav_run_stats stats;
    st = trav_engine_run(engine, &points, probs, n, labels, n, &stats);
    if (st != TRAV_STATUS_OK) {
        return fail("trav_engine_run", st);
    }
    unsigned floor_trav = 0, wall_trav = 0, used = 0;
    for (size_t i = 0; i < n; i++) {
        if (labels[i] == 255u) {
            continue;
        }
        used++;
        if (labels[i] > 1u) {
            fprintf(stderr, "trav_hello: point %zu: label %u\n", i, (unsigned)labels[i]);
            return 1;
        }
        if (i < N_FLOOR) {
            floor_trav += labels[i];
        } else {
            wall_trav += labels[i];
        }
    }
    if (used != stats.points_used || used != n ||
        floor_trav + wall_trav != stats.points_traversable) {
        fprintf(stderr, "trav_hello: %u used / %u traversable, stats say %u / %u\n", used,
                floor_trav + wall_trav, (unsigned)stats.points_used,
                (unsigned)stats.points_traversable);
        return 1;
    }
    const trav_grid_settings gs = trav_grid_settings_default();
    trav_grid_stats gst;
    st = trav_occupancy_grid(&points, probs, labels, &gs, grid, sizeof grid, &gst);
    if (st != TRAV_STATUS_OK) {
        return fail("trav_occupancy_grid", st);
    }
    printf("trav_hello: %zu points, %u voxels, threshold %.4f\n", n, (unsigned)stats.voxels[0],
           (double)stats.threshold);
    printf("floor: %u of %u points traversable\n", floor_trav, N_FLOOR);
    printf("wall:  %u of %u points traversable\n", wall_trav, WALL_SIDE * WALL_SIDE);
    printf("grid:  %u x %u cells of %.2f m, %u known\n", (unsigned)gs.width, (unsigned)gs.height,
           (double)gs.resolution, (unsigned)gst.known_cells);
    return 0;
}
