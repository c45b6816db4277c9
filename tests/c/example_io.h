/* Shared by the firmware-style example programs of tests/c: the ABI version check, the
 * status report, and reading a KITTI-style .bin scan (N x 4 little-endian float32) into a
 * static buffer. Header-only (static functions): each program is one translation unit. */
#ifndef TRAV_EXAMPLE_IO_H
#define TRAV_EXAMPLE_IO_H

#include <stdio.h>

#include "trav.h"

/* 0 when the library's ABI matches the header's (same major, minor at least the header's). */
static int example_abi_ok(const char *prog) {
    if ((trav_abi_version() >> 16) != (TRAV_ABI_VERSION >> 16) ||
        trav_abi_version() < TRAV_ABI_VERSION) {
        fprintf(stderr, "%s: library ABI 0x%08x, header 0x%08x\n", prog,
                (unsigned)trav_abi_version(), (unsigned)TRAV_ABI_VERSION);
        return 1;
    }
    return 0;
}

/* Prints the failing call and its status; returns the exit status 1. */
static int example_fail(const char *prog, const char *what, trav_status st) {
    fprintf(stderr, "%s: %s: %s (%d)\n", prog, what, trav_status_str(st), (int)st);
    return 1;
}

/* Reads at most max_points points of a .bin scan into scan (4 floats each); 0 on success
 * with *n the point count (possibly 0). */
static int example_read_bin(const char *prog, const char *path, float *scan, size_t max_points,
                            size_t *n) {
    FILE *f = fopen(path, "rb");
    if (f == NULL) {
        perror(path);
        return 1;
    }
    size_t floats = fread(scan, sizeof scan[0], max_points * 4u, f);
    int more = fgetc(f) != EOF;
    fclose(f);
    if (more || floats % 4u != 0) {
        fprintf(stderr, "%s: %s: not a .bin scan of at most %zu points\n", prog, path,
                max_points);
        return 1;
    }
    *n = floats / 4u;
    return 0;
}

#endif
