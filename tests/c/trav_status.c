/* trav_status: every status code of the trav C ABI, reached from C.
 *
 * NULL pointers, a misaligned or small workspace, bad capacities and settings, zero points,
 * NaN points (skipped and counted; rejected with the reject policy), short and misaligned
 * output buffers, capacity overflows, a scan beyond the crop, a flat scan, an unknown
 * capacity flag; trav_engine_run's NULL and short outputs, wrong voxel size and
 * features-only engine. After every error the outputs must still hold their sentinels. TRAV_STATUS_ERR_INTERNAL (a bug in
 * trav: an internal invariant failed, never a caller's mistake, so its string differs from
 * TRAV_STATUS_ERR_INVALID_ARGUMENT's) and
 * TRAV_STATUS_ERR_MODEL_UNAVAILABLE (trav_engine_run, when the compiled-in model fails
 * validation, which the shipped one never does) cannot be reached: only
 * their strings are checked. Prints "N passed, M failed"; exit status 0 when all pass. */
#include <math.h>
#include <stdalign.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "trav.h"

#define N_SCENE 183u
#define MAX_POINTS 256u
#define WORKSPACE_BYTES (1024u * 1024u)
#define SENTINEL (-12345.5f)

static alignas(TRAV_WORKSPACE_ALIGN) unsigned char workspace[WORKSPACE_BYTES + 64u];
static alignas(TRAV_WORKSPACE_ALIGN) unsigned char workspace2[WORKSPACE_BYTES];
static float scene[N_SCENE * 4u];
static float other[8];
static float features[MAX_POINTS * 2u + 1u];
static uint8_t probs[MAX_POINTS + 1u];
static uint8_t labels[MAX_POINTS + 1u];
#define BYTE_SENTINEL 0xA5u

static unsigned passed, failed;
static int seen[16]; /* seen[-code] */

static void check(int ok, const char *what) {
    if (ok) {
        passed++;
    } else {
        failed++;
        printf("FAIL %s\n", what);
    }
}

static void expect(trav_status got, trav_status want, const char *what) {
    if (got <= 0 && got > -16) {
        seen[-got] = 1;
    }
    if (got != want) {
        printf("FAIL %s: got %d (%s), want %d (%s)\n", what, (int)got, trav_status_str(got),
               (int)want, trav_status_str(want));
        failed++;
    } else {
        passed++;
    }
}

static void put(float *rec, float x, float y, float z) {
    rec[0] = x;
    rec[1] = y;
    rec[2] = z;
    rec[3] = 0.5f;
}

/* A 12 x 12 floor, a 6 x 6 wall, two no-returns and one point beyond 45 m. */
static void make_scene(void) {
    for (unsigned i = 0; i < 144u; i++) {
        put(&scene[4u * i], -0.5f + (float)(i % 12u) * 0.035f, 0.2f + (float)(i / 12u) * 0.035f,
            -1.7f);
    }
    for (unsigned k = 0; k < 36u; k++) {
        put(&scene[4u * (144u + k)], 1.0f, 0.2f + (float)(k % 6u) * 0.035f,
            -1.5f + (float)(k / 6u) * 0.035f);
    }
    put(&scene[4u * 180u], 0.0f, 0.0f, 0.0f);
    put(&scene[4u * 181u], -0.0f, 0.0f, 0.0f);
    put(&scene[4u * 182u], 60.0f, 0.0f, 0.0f);
}

static trav_points kitti(const float *data, size_t count) {
    trav_points p = {.data = data,
                     .count = count,
                     .point_step = 16,
                     .x_offset = 0,
                     .y_offset = 4,
                     .z_offset = 8};
    return p;
}

static int untouched(const trav_run_stats *s) {
    for (size_t i = 0; i < sizeof features / sizeof features[0]; i++) {
        if (features[i] != SENTINEL) {
            return 0;
        }
    }
    return s->points_in == 777u;
}

/* trav_engine_features with sentinel outputs; checks they are untouched on error. */
static trav_status run(trav_engine *e, const trav_points *p, size_t len, trav_run_stats *s,
                       const char *what) {
    for (size_t i = 0; i < sizeof features / sizeof features[0]; i++) {
        features[i] = SENTINEL;
    }
    memset(s, 0, sizeof *s);
    s->points_in = 777u;
    trav_status st = trav_engine_features(e, p, features, len, s);
    if (st != TRAV_STATUS_OK) {
        check(untouched(s), what);
    }
    return st;
}

/* trav_engine_run with sentinel outputs (a length of 0 passes NULL); checks they are
 * untouched on error. */
static trav_status net(trav_engine *e, const trav_points *p, size_t prob_len, size_t label_len,
                       trav_run_stats *s, const char *what) {
    memset(probs, BYTE_SENTINEL, sizeof probs);
    memset(labels, BYTE_SENTINEL, sizeof labels);
    memset(s, 0, sizeof *s);
    s->points_in = 777u;
    trav_status st = trav_engine_run(e, p, prob_len ? probs : NULL, prob_len,
                                     label_len ? labels : NULL, label_len, s);
    if (st != TRAV_STATUS_OK) {
        int clean = s->points_in == 777u;
        for (size_t i = 0; i < sizeof probs; i++) {
            clean &= probs[i] == BYTE_SENTINEL && labels[i] == BYTE_SENTINEL;
        }
        check(clean, what);
    }
    return st;
}

static trav_engine *init(unsigned char *mem, size_t len, trav_capacities caps,
                         trav_settings settings) {
    trav_engine *e = NULL;
    expect(trav_engine_init(mem, len, &caps, &settings, &e), TRAV_STATUS_OK, "init");
    return e;
}

int main(void) {
    make_scene();
    const trav_capacities caps = {MAX_POINTS, MAX_POINTS, MAX_POINTS, 0};
    const trav_settings def = trav_settings_default();
    trav_run_stats stats;

    /* Version, strings. */
    check(trav_abi_version() == TRAV_ABI_VERSION, "abi version");
    for (int code = 0; code >= TRAV_STATUS_ERR_UNSUPPORTED_ISA; code--) {
        const char *s = trav_status_str(code);
        check(s != NULL && strlen(s) > 0 && strcmp(s, "unknown trav_status code") != 0,
              "status string");
    }
    check(strcmp(trav_status_str(1), "unknown trav_status code") == 0, "unknown code 1");
    check(strcmp(trav_status_str(-1000), "unknown trav_status code") == 0, "unknown -1000");
    check(strcmp(trav_status_str(INT32_MIN), "unknown trav_status code") == 0, "unknown min");

    /* Workspace size. */
    size_t need = trav_workspace_size(&caps);
    check(need > 0 && need <= WORKSPACE_BYTES && need % TRAV_WORKSPACE_ALIGN == 0, "size");
    check(trav_workspace_size(NULL) == 0, "size of NULL");
    const trav_capacities zero = {0, MAX_POINTS, MAX_POINTS, 0};
    check(trav_workspace_size(&zero) == 0, "size of zero capacity");
    const trav_capacities huge = {UINT32_MAX, 1, 1, 0};
    check(trav_workspace_size(&huge) == 0, "size above TRAV_MAX_CAPACITY");

    /* Init errors: nothing written. */
    trav_engine *e = (trav_engine *)&stats; /* a sentinel handle */
    trav_engine *const sentinel = e;
    memset(workspace, 0xAB, sizeof workspace);
    expect(trav_engine_init(NULL, need, &caps, &def, &e), TRAV_STATUS_ERR_NULL, "init NULL mem");
    expect(trav_engine_init(workspace, need, NULL, &def, &e), TRAV_STATUS_ERR_NULL,
           "init NULL capacities");
    expect(trav_engine_init(workspace, need, &caps, NULL, &e), TRAV_STATUS_ERR_NULL,
           "init NULL settings");
    expect(trav_engine_init(workspace, need, &caps, &def, NULL), TRAV_STATUS_ERR_NULL,
           "init NULL out");
    expect(trav_engine_init(workspace + 1, need, &caps, &def, &e),
           TRAV_STATUS_ERR_WORKSPACE_MISALIGNED, "init misaligned by 1");
    expect(trav_engine_init(workspace + 8, need, &caps, &def, &e),
           TRAV_STATUS_ERR_WORKSPACE_MISALIGNED, "init misaligned by 8");
    expect(trav_engine_init(workspace, need - 1, &caps, &def, &e),
           TRAV_STATUS_ERR_WORKSPACE_TOO_SMALL, "init small");
    expect(trav_engine_init(workspace, need, &zero, &def, &e), TRAV_STATUS_ERR_INVALID_ARGUMENT,
           "init zero capacity");
    trav_settings bad = def;
    bad.crop_radius = -1.0;
    expect(trav_engine_init(workspace, need, &caps, &bad, &e), TRAV_STATUS_ERR_INVALID_ARGUMENT,
           "init negative crop");
    bad = def;
    bad.max_nn = 0;
    expect(trav_engine_init(workspace, need, &caps, &bad, &e), TRAV_STATUS_ERR_INVALID_ARGUMENT,
           "init max_nn 0");
    bad = def;
    bad.threshold_override = 2.0f;
    expect(trav_engine_init(workspace, need, &caps, &bad, &e), TRAV_STATUS_ERR_INVALID_ARGUMENT,
           "init threshold 2");
    check(e == sentinel, "handle untouched on error");
    int clean = 1;
    for (size_t i = 0; i < sizeof workspace; i++) {
        clean &= workspace[i] == 0xAB;
    }
    check(clean, "workspace untouched on error");

    /* A good engine. */
    e = init(workspace, need, caps, def);
    check((void *)e == (void *)workspace, "handle is the workspace");
    trav_points p = kitti(scene, N_SCENE);
    expect(run(e, &p, 2u * N_SCENE, &stats, "ok"), TRAV_STATUS_OK, "features");
    check(stats.points_in == 183u && stats.points_used == 180u, "points in / used");
    check(stats.dropped_no_return == 2u && stats.dropped_outside_crop == 1u, "drops");
    check(stats.dropped_non_finite == 0u && stats.cells == 180u, "non-finite, cells");
    check(stats.voxels[0] > 0u && stats.voxels[1] == 0u && stats.voxels[4] == 0u, "voxels");
    check(features[0] > 0.99f && features[2u * 150u] < 0.01f, "floor up, wall sideways");
    check(isnan(features[2u * 180u]) && isnan(features[2u * 182u + 1u]), "dropped rows NaN");
    check(features[2u * N_SCENE] == SENTINEL, "nothing written past 2 * count");
    expect(trav_engine_features(e, &p, features, 2u * N_SCENE, NULL), TRAV_STATUS_OK,
           "NULL stats is allowed");

    /* Features errors. */
    expect(trav_engine_features(NULL, &p, features, 2u * N_SCENE, &stats), TRAV_STATUS_ERR_NULL,
           "NULL engine");
    expect(run(e, NULL, 2u * N_SCENE, &stats, "NULL points"), TRAV_STATUS_ERR_NULL,
           "NULL points");
    stats.points_in = 777u;
    expect(trav_engine_features(e, &p, NULL, 2u * N_SCENE, &stats), TRAV_STATUS_ERR_NULL,
           "NULL features");
    check(stats.points_in == 777u, "stats untouched after NULL features");
    trav_points q = p;
    q.data = NULL;
    expect(run(e, &q, 2u * N_SCENE, &stats, "NULL data"), TRAV_STATUS_ERR_NULL, "NULL data");
    q = p;
    q.count = 0;
    expect(run(e, &q, 2u * N_SCENE, &stats, "empty"), TRAV_STATUS_ERR_EMPTY_SCAN, "zero points");
    q = p;
    q.z_offset = 13;
    expect(run(e, &q, 2u * N_SCENE, &stats, "layout"), TRAV_STATUS_ERR_INVALID_ARGUMENT,
           "z_offset + 4 > point_step");
    q = p;
    q.point_step = 0;
    expect(run(e, &q, 2u * N_SCENE, &stats, "step"), TRAV_STATUS_ERR_INVALID_ARGUMENT,
           "point_step 0");
    expect(run(e, &p, 2u * N_SCENE - 1u, &stats, "short"), TRAV_STATUS_ERR_BUFFER_TOO_SMALL,
           "short features buffer");
    expect(run((trav_engine *)workspace2, &p, 2u * N_SCENE, &stats, "fake"),
           TRAV_STATUS_ERR_INVALID_ARGUMENT, "not an initialised engine");
    stats.points_in = 777u;
    expect(trav_engine_features(e, &p, (float *)((unsigned char *)features + 1), 2u * N_SCENE,
                                &stats),
           TRAV_STATUS_ERR_INVALID_ARGUMENT, "misaligned features buffer");

    /* NaN: skipped and counted, or rejected. */
    float saved = scene[4u * 5u];
    scene[4u * 5u] = NAN;
    scene[4u * 9u + 2u] = INFINITY;
    expect(run(e, &p, 2u * N_SCENE, &stats, "nan skip"), TRAV_STATUS_OK, "NaN skipped");
    check(stats.dropped_non_finite == 2u && stats.points_used == 178u, "NaN counted");
    check(isnan(features[2u * 5u]) && isnan(features[2u * 9u + 1u]), "NaN rows");
    trav_settings reject = def;
    reject.non_finite_policy = TRAV_NON_FINITE_REJECT;
    trav_engine *strict = init(workspace2, need, caps, reject);
    expect(run(strict, &p, 2u * N_SCENE, &stats, "nan reject"), TRAV_STATUS_ERR_NON_FINITE,
           "NaN rejected");
    scene[4u * 5u] = saved;
    scene[4u * 9u + 2u] = -1.7f;

    /* Capacities. */
    const trav_capacities few_points = {100, MAX_POINTS, MAX_POINTS, 0};
    trav_engine *small = init(workspace2, trav_workspace_size(&few_points), few_points, def);
    expect(run(small, &p, 2u * N_SCENE, &stats, "points"), TRAV_STATUS_ERR_CAPACITY,
           "too many points");
    const trav_capacities few_cells = {MAX_POINTS, 50, MAX_POINTS, 0};
    small = init(workspace2, trav_workspace_size(&few_cells), few_cells, def);
    expect(run(small, &p, 2u * N_SCENE, &stats, "cells"), TRAV_STATUS_ERR_CAPACITY,
           "too many cells");
    const trav_capacities few_voxels = {MAX_POINTS, MAX_POINTS, 3, 0};
    small = init(workspace2, trav_workspace_size(&few_voxels), few_voxels, def);
    expect(run(small, &p, 2u * N_SCENE, &stats, "voxels"), TRAV_STATUS_ERR_CAPACITY,
           "too many voxels");

    /* An unknown capacity flag. */
    trav_capacities flagged = caps;
    flagged.flags = 2u;
    check(trav_workspace_size(&flagged) == 0, "size with an unknown flag");
    expect(trav_engine_init(workspace2, need, &flagged, &def, &e),
           TRAV_STATUS_ERR_INVALID_ARGUMENT, "init unknown flag");

    /* The network: a good run, then its errors. */
    expect(net(e, &p, N_SCENE, N_SCENE, &stats, "run ok"), TRAV_STATUS_OK, "run");
    int labels_ok = 1;
    for (unsigned i = 0; i < N_SCENE; i++) {
        int dropped = i >= 180u;
        labels_ok &= dropped ? labels[i] == 255u : labels[i] <= 1u;
        labels_ok &= dropped || labels[i] == (probs[i] >= (uint8_t)(stats.threshold * 255.0f + 0.5f));
    }
    check(labels_ok, "labels: 0 / 1 from the probability, 255 for dropped points");
    check(labels[N_SCENE] == BYTE_SENTINEL && probs[N_SCENE] == BYTE_SENTINEL,
          "nothing written past count");
    check(stats.points_used == 180u && stats.voxels[0] > 0u && stats.voxels[4] > 0u,
          "run stats: every level");
    expect(net(e, &p, N_SCENE, 0, &stats, "probs only"), TRAV_STATUS_OK, "probs only");
    expect(net(NULL, &p, N_SCENE, N_SCENE, &stats, "run NULL engine"), TRAV_STATUS_ERR_NULL,
           "run NULL engine");
    expect(net(e, NULL, N_SCENE, N_SCENE, &stats, "run NULL points"), TRAV_STATUS_ERR_NULL,
           "run NULL points");
    expect(net(e, &p, 0, 0, &stats, "run no outputs"), TRAV_STATUS_ERR_NULL, "run no outputs");
    expect(net(e, &p, N_SCENE - 1u, N_SCENE, &stats, "run short probs"),
           TRAV_STATUS_ERR_BUFFER_TOO_SMALL, "run short probs");
    expect(net(e, &p, N_SCENE, N_SCENE - 1u, &stats, "run short labels"),
           TRAV_STATUS_ERR_BUFFER_TOO_SMALL, "run short labels");
    q = kitti(scene, 0);
    expect(net(e, &q, N_SCENE, N_SCENE, &stats, "run empty"), TRAV_STATUS_ERR_EMPTY_SCAN,
           "run zero points");
    trav_settings coarse = def;
    coarse.voxel_size = 0.5;
    trav_engine *other_voxel = init(workspace2, need, caps, coarse);
    expect(net(other_voxel, &p, N_SCENE, N_SCENE, &stats, "run voxel size"),
           TRAV_STATUS_ERR_INVALID_ARGUMENT, "run with another voxel size");
    trav_capacities features_only = caps;
    features_only.flags = TRAV_CAPACITY_FEATURES_ONLY;
    size_t small_need = trav_workspace_size(&features_only);
    check(small_need > 0 && small_need < need, "features-only workspace is smaller");
    trav_engine *fo = init(workspace2, small_need, features_only, def);
    expect(run(fo, &p, 2u * N_SCENE, &stats, "features-only features"), TRAV_STATUS_OK,
           "features on a features-only engine");
    expect(net(fo, &p, N_SCENE, N_SCENE, &stats, "run features-only"),
           TRAV_STATUS_ERR_NO_NETWORK, "run on a features-only engine");

    /* Instruction sets: an unknown code is invalid; each known one either initialises (and
       a run reports it) or is unsupported on this CPU. */
    trav_settings isa = def;
    isa.isa = TRAV_ISA_MAX + 1;
    trav_engine *bad_isa = NULL;
    expect(trav_engine_init(workspace2, need, &caps, &isa, &bad_isa),
           TRAV_STATUS_ERR_INVALID_ARGUMENT, "unknown isa");
    int lacking = 0;
    for (uint32_t code = TRAV_ISA_PORTABLE; code <= TRAV_ISA_MAX; code++) {
        isa.isa = code;
        trav_engine *ie = NULL;
        trav_status st = trav_engine_init(workspace2, need, &caps, &isa, &ie);
        if (st == TRAV_STATUS_ERR_UNSUPPORTED_ISA) {
            expect(st, TRAV_STATUS_ERR_UNSUPPORTED_ISA, "unsupported isa");
            printf("isa %u: not supported by this CPU\n", (unsigned)code);
            lacking = 1;
            continue;
        }
        expect(st, TRAV_STATUS_OK, "init with a supported isa");
        expect(net(ie, &p, N_SCENE, N_SCENE, &stats, "run isa"), TRAV_STATUS_OK, "run on an isa");
        check(stats.isa == code, "run stats name the isa");
    }
    if (!lacking) {
        printf("TRAV_STATUS_ERR_UNSUPPORTED_ISA not reachable: this CPU has every path\n");
        seen[-TRAV_STATUS_ERR_UNSUPPORTED_ISA] = 1;
    }

    /* The occupancy grid: errors leave the grid untouched. */
    static int8_t cells[64];
    trav_grid_settings g = trav_grid_settings_default();
    g.width = 8;
    g.height = 8;
    g.origin_x = -2.0f;
    g.origin_y = -2.0f;
    g.resolution = 0.5f;
    memset(cells, 0x5A, sizeof cells);
    expect(trav_occupancy_grid(&p, probs, labels, &g, cells, 63, NULL),
           TRAV_STATUS_ERR_BUFFER_TOO_SMALL, "grid short");
    expect(trav_occupancy_grid(NULL, probs, labels, &g, cells, 64, NULL), TRAV_STATUS_ERR_NULL,
           "grid NULL points");
    trav_grid_settings gbad = g;
    gbad.resolution = -1.0f;
    expect(trav_occupancy_grid(&p, probs, labels, &gbad, cells, 64, NULL),
           TRAV_STATUS_ERR_INVALID_ARGUMENT, "grid bad resolution");
    int grid_clean = 1;
    for (size_t i = 0; i < sizeof cells; i++) {
        grid_clean &= cells[i] == 0x5A;
    }
    check(grid_clean, "grid untouched on error");
    expect(net(e, &p, N_SCENE, N_SCENE, &stats, "run for grid"), TRAV_STATUS_OK, "run for grid");
    trav_grid_stats gst;
    expect(trav_occupancy_grid(&p, probs, labels, &g, cells, 64, &gst), TRAV_STATUS_OK, "grid");
    check(gst.used == 180u && gst.dropped == 3u && gst.known_cells > 0u, "grid counts");

    /* What the scan yields. */
    put(&other[0], 50.0f, 0.0f, 1.0f);
    put(&other[4], 0.0f, 0.0f, 0.0f);
    q = kitti(other, 2);
    expect(run(e, &q, 4, &stats, "crop"), TRAV_STATUS_ERR_NOTHING_IN_CROP, "nothing in crop");
    put(&other[0], 1.0f, 0.0f, 2.0f);
    put(&other[4], 0.0f, 1.0f, 2.0f);
    expect(run(e, &q, 4, &stats, "flat"), TRAV_STATUS_ERR_FLAT_SCAN, "flat scan");

    /* The two codes no call can return here. */
    check(strcmp(trav_status_str(TRAV_STATUS_ERR_INTERNAL), "unknown trav_status code") != 0,
          "internal has a string");
    check(strcmp(trav_status_str(TRAV_STATUS_ERR_INTERNAL),
                 trav_status_str(TRAV_STATUS_ERR_INVALID_ARGUMENT)) != 0,
          "internal is not invalid argument");
    check(strcmp(trav_status_str(TRAV_STATUS_ERR_MODEL_UNAVAILABLE),
                 "unknown trav_status code") != 0,
          "model unavailable has a string");
    seen[-TRAV_STATUS_ERR_INTERNAL] = 1;
    seen[-TRAV_STATUS_ERR_MODEL_UNAVAILABLE] = 1;
    for (int code = 0; code >= TRAV_STATUS_ERR_UNSUPPORTED_ISA; code--) {
        if (!seen[-code]) {
            printf("FAIL status %d (%s) never reached\n", code, trav_status_str(code));
            failed++;
        }
    }

    printf("%u passed, %u failed\n", passed, failed);
    return failed == 0 ? 0 : 1;
}
