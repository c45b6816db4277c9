/* trav_threads: two engines on two POSIX threads at once give the same bits as serial runs.
 *
 *   trav_threads SCAN.bin [FRAMES]
 *
 * reads a KITTI-layout .bin scan (at most MAX_POINTS points are used), makes FRAMES frames
 * (default 4) by rotating it about z, runs them serially on one engine (which also measures
 * the voxels per level), then sizes two engines with exactly those per-level capacities
 * (trav_workspace_size_levels / trav_engine_init_levels) and runs every frame on both at the
 * same time, thread 1 in reverse order. Exit status 0 when every probability and label
 * equals the serial run's and the guard bytes after each workspace are untouched. */
#include <math.h>
#include <pthread.h>
#include <stdalign.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "example_io.h"
#include "trav.h"

#define MAX_POINTS 3000u
#define MAX_FRAMES 16u
#define GUARD 256u
#define GUARD_BYTE 0xA5u

static float scan[MAX_POINTS * 4u];
static float frames[MAX_FRAMES][MAX_POINTS * 4u];
static uint8_t serial_probs[MAX_FRAMES][MAX_POINTS];
static uint8_t serial_labels[MAX_FRAMES][MAX_POINTS];

typedef struct worker {
    trav_engine *engine;
    size_t n, frames;
    int reverse;
    int failures;
    uint8_t probs[MAX_FRAMES][MAX_POINTS];
    uint8_t labels[MAX_FRAMES][MAX_POINTS];
} worker;

/* The first (at most) max_points points of a .bin scan; 0 on success. */
static int read_prefix(const char *path, float *dst, size_t max_points, size_t *n) {
    FILE *f = fopen(path, "rb");
    if (f == NULL) {
        perror(path);
        return 1;
    }
    size_t floats = fread(dst, sizeof dst[0], max_points * 4u, f);
    fclose(f);
    *n = floats / 4u;
    return 0;
}

static trav_points view(const float *data, size_t n) {
    const trav_points p = {.data = data,
                           .count = n,
                           .point_step = 4u * sizeof(float),
                           .x_offset = 0,
                           .y_offset = sizeof(float),
                           .z_offset = 2u * sizeof(float)};
    return p;
}

static void *work(void *arg) {
    worker *w = arg;
    for (size_t i = 0; i < w->frames; i++) {
        size_t k = w->reverse ? w->frames - 1u - i : i;
        const trav_points pts = view(frames[k], w->n);
        if (trav_engine_run(w->engine, &pts, w->probs[k], w->n, w->labels[k], w->n, NULL) !=
            TRAV_STATUS_OK) {
            w->failures++;
        }
    }
    return NULL;
}

/* An aligned workspace of `len` bytes followed by GUARD guard bytes. */
static unsigned char *guarded(size_t len) {
    unsigned char *mem = aligned_alloc(TRAV_WORKSPACE_ALIGN, len + GUARD);
    if (mem != NULL) {
        memset(mem + len, GUARD_BYTE, GUARD);
    }
    return mem;
}

static int guard_ok(const unsigned char *mem, size_t len) {
    for (size_t i = 0; i < GUARD; i++) {
        if (mem[len + i] != GUARD_BYTE) {
            return 0;
        }
    }
    return 1;
}

int main(int argc, char **argv) {
    if (argc < 2 || argc > 3) {
        fprintf(stderr, "usage: %s SCAN.bin [FRAMES]\n", argv[0]);
        return 2;
    }
    (void)example_read_bin; /* reads whole scans only; this program takes a prefix */
    if (example_abi_ok("trav_threads") != 0) {
        return 1;
    }
    size_t nframes = argc == 3 ? (size_t)strtoul(argv[2], NULL, 10) : 4u;
    if (nframes == 0 || nframes > MAX_FRAMES) {
        fprintf(stderr, "trav_threads: FRAMES must be 1..%u\n", MAX_FRAMES);
        return 2;
    }
    size_t n = 0;
    if (read_prefix(argv[1], scan, MAX_POINTS, &n) != 0 || n == 0) {
        return 1;
    }
    for (size_t k = 0; k < nframes; k++) {
        const float a = 0.7f * (float)k, c = cosf(a), s = sinf(a);
        for (size_t i = 0; i < n; i++) {
            const float *p = &scan[4u * i];
            float *q = &frames[k][4u * i];
            q[0] = c * p[0] - s * p[1];
            q[1] = s * p[0] + c * p[1];
            q[2] = p[2];
            q[3] = p[3];
        }
    }

    /* Serial runs on a conservatively sized engine; they measure the voxels per level. */
    const trav_capacities caps0 = {
        .max_points = (uint32_t)n, .max_cells = (uint32_t)n, .max_voxels = (uint32_t)n};
    const trav_settings settings = trav_settings_default();
    const size_t len0 = trav_workspace_size(&caps0);
    unsigned char *mem0 = guarded(len0);
    trav_engine *e0 = NULL;
    if (mem0 == NULL || trav_engine_init(mem0, len0, &caps0, &settings, &e0) != TRAV_STATUS_OK) {
        fprintf(stderr, "trav_threads: serial engine init failed\n");
        return 1;
    }
    uint32_t most[TRAV_LEVELS] = {0};
    uint32_t cells = 0;
    for (size_t k = 0; k < nframes; k++) {
        const trav_points pts = view(frames[k], n);
        trav_run_stats st;
        trav_status r = trav_engine_run(e0, &pts, serial_probs[k], n, serial_labels[k], n, &st);
        if (r != TRAV_STATUS_OK) {
            return example_fail("trav_threads", "trav_engine_run (serial)", r);
        }
        for (size_t l = 0; l < TRAV_LEVELS; l++) {
            most[l] = st.voxels[l] > most[l] ? st.voxels[l] : most[l];
        }
        cells = st.cells > cells ? st.cells : cells;
    }

    /* Two engines sized for exactly those counts, one per thread. */
    const trav_capacities caps = {
        .max_points = (uint32_t)n, .max_cells = cells, .max_voxels = most[0]};
    const trav_level_capacities levels = {.max_voxels = {most[1], most[2], most[3], most[4]}};
    const size_t len = trav_workspace_size_levels(&caps, &levels);
    static worker w[2];
    unsigned char *mem[2];
    for (int t = 0; t < 2; t++) {
        mem[t] = guarded(len);
        if (mem[t] == NULL ||
            trav_engine_init_levels(mem[t], len, &caps, &levels, &settings, &w[t].engine) !=
                TRAV_STATUS_OK) {
            fprintf(stderr, "trav_threads: engine %d init failed\n", t);
            return 1;
        }
        w[t].n = n;
        w[t].frames = nframes;
        w[t].reverse = t;
    }
    pthread_t th[2];
    for (int t = 0; t < 2; t++) {
        if (pthread_create(&th[t], NULL, work, &w[t]) != 0) {
            fprintf(stderr, "trav_threads: pthread_create failed\n");
            return 1;
        }
    }
    for (int t = 0; t < 2; t++) {
        pthread_join(th[t], NULL);
    }
    int bad = 0;
    for (int t = 0; t < 2; t++) {
        bad += w[t].failures;
        bad += !guard_ok(mem[t], len);
        for (size_t k = 0; k < nframes; k++) {
            bad += memcmp(w[t].probs[k], serial_probs[k], n) != 0;
            bad += memcmp(w[t].labels[k], serial_labels[k], n) != 0;
        }
    }
    bad += !guard_ok(mem0, len0);
    printf("trav_threads: %zu points, %zu frames x 2 threads, workspace %zu bytes per engine "
           "(%zu conservative): %s\n",
           n, nframes, len, len0, bad ? "DIFFERENT" : "same bits as serial");
    free(mem0);
    free(mem[0]);
    free(mem[1]);
    return bad ? 1 : 0;
}
