#!/usr/bin/env bash
# The CI steps of the C ABI (STYLE 7.7, 7.11 steps 5 and 6, and section 8):
#
#   1. no_std gate + no-panic probe: `cargo rustc -p trav-ffi` ALONE, release, with the
#      `panic-link-check` feature (a std dependency fails it with E0152, duplicate
#      `panic_impl`); then a release C link with `-Wl,--gc-sections`, which fails with
#      "undefined reference to `trav_panic_is_reachable'" if any panic path survives;
#   2. the static and shared libraries (normal panic handler);
#   3. the C programs of tests/c, `cc -std=c11 -Wall -Wextra -Werror`, against both;
#   4. run them under `valgrind --error-exitcode=1 --leak-check=full` (trav_run and
#      trav_threads, two engines on two pthreads against serial runs: the network,
#      only on a 3,000-point crop of the scan: valgrind's emulated CPU reports AVX2 but not
#      AVX-512 in cpuid, so the library's run-time dispatch picks the AVX2 kernels there by
#      detection alone), and compare that run's labels with `trav infer`'s on the same crop;
#   5. compare the C program's features on a KITTI scan with `trav features` (byte for byte
#      against the .npy payload), when that command exists;
#   6. run trav_run natively on the whole scan and compare its labels with `trav infer`'s
#      (label = u8 probability >= the model's u8 threshold; NaN = dropped): must be identical.
#
# The crate lists only `rlib` (see ffi/Cargo.toml): the C libraries are built with
# `cargo rustc --crate-type staticlib,cdylib` and `panic = "abort"` set on the command line.
#
# Usage: scripts/ffi-check.sh [SCAN.bin]   (default: SemanticKITTI 00/000000)
# Honours CARGO_TARGET_DIR (default: target); artefacts go to $CARGO_TARGET_DIR/ffi-check.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
SCAN=${1:-data/semantickitti/sequences/00/velodyne/000000.bin}
TARGET=${CARGO_TARGET_DIR:-$ROOT/target}
OUT=$TARGET/ffi-check
# The C libraries are built for baseline x86-64 (no target-cpu: they run on any x86-64 and
# pick AVX2 / AVX-VNNI / AVX-512 VNNI kernels with cpuid at run time), with panic = abort,
# in a target dir of their own.
FFI_ENV=(env CARGO_TARGET_DIR="$TARGET/ffi-build")
FFI_RELEASE=$TARGET/ffi-build/release
CC=${CC:-cc}
CFLAGS=(-std=c11 -Wall -Wextra -Werror -O2 -I"$ROOT/ffi/include")
VALGRIND=(valgrind --error-exitcode=1 --leak-check=full --errors-for-leak-kinds=all -q)
ABORT=(--config 'profile.release.panic="abort"')
mkdir -p "$OUT/check" "$OUT/static" "$OUT/shared"
step() { printf '\n== ffi-check: %s\n' "$*"; }

step "1/6 no_std gate: trav-ffi alone, release, panic-link-check"
"${FFI_ENV[@]}" cargo rustc -p trav-ffi --release --lib --crate-type staticlib --features panic-link-check "${ABORT[@]}"
cp "$FFI_RELEASE/libtrav_ffi.a" "$OUT/check/libtrav_ffi.a"
step "1/6 no-panic link check (-Wl,--gc-sections)"
PANIC_FREE=1
for prog in trav_features trav_status trav_run; do
    # Compile first (a C error fails here, not as a "reachable panic"), then link.
    "$CC" "${CFLAGS[@]}" -c "tests/c/$prog.c" -o "$OUT/check/$prog.o"
    if ! "$CC" "$OUT/check/$prog.o" "$OUT/check/libtrav_ffi.a" -Wl,--gc-sections \
        -lm -o "$OUT/check/$prog" 2>"$OUT/check/$prog.link.log"; then
        cat "$OUT/check/$prog.link.log"
        PANIC_FREE=0
    fi
done

step "2/6 static and shared libraries"
"${FFI_ENV[@]}" cargo rustc -p trav-ffi --release --lib --crate-type staticlib,cdylib "${ABORT[@]}"
cp "$FFI_RELEASE/libtrav_ffi.a" "$OUT/static/"
cp "$FFI_RELEASE/libtrav_ffi.so" "$OUT/shared/"

if [ "$PANIC_FREE" = 1 ]; then
    echo "linked: no reachable panic"
else
    # Name the functions that keep a panic reachable: those of the gc'ed binary (linked with
    # the trapping handler) with a relocation to a panic entry point in the library objects.
    echo "FAIL: a panic is reachable from the C ABI."
    # The precise chain, from the toolchain's lld: which live function references each
    # panic entry point, up to the C entry point.
    GCC_LD="$(rustc --print sysroot)/lib/rustlib/$(rustc -vV | sed -n 's/^host: //p')/bin/gcc-ld"
    if [ -x "$GCC_LD/ld.lld" ]; then
        echo "Why each panic symbol is live (lld --why-live):"
        "$CC" -B"$GCC_LD" -fuse-ld=lld "$OUT/check/trav_run.o" "$OUT/check/libtrav_ffi.a" \
            -Wl,--gc-sections -Wl,--why-live='*panic*' -Wl,--unresolved-symbols=ignore-all \
            -lm -o "$OUT/check/why_live" 2>&1 | (c++filt 2>/dev/null || cat) | head -n 60 || true
    fi
    echo "Functions that call a panic entry point:"
    rm -rf "$OUT/check/objs" && mkdir -p "$OUT/check/objs"
    (cd "$OUT/check/objs" && ar x "$OUT/static/libtrav_ffi.a")
    "$CC" "${CFLAGS[@]}" -no-pie tests/c/trav_features.c "$OUT/static/libtrav_ffi.a" \
        -Wl,--gc-sections -lm -o "$OUT/check/gc_probe"
    nm -C "$OUT/check/gc_probe" | sed -E 's/^[0-9a-f]+ [tTwW] //' | sort -u >"$OUT/check/kept.txt"
    for o in "$OUT"/check/objs/trav_*.o; do objdump -dr -C "$o"; done 2>/dev/null \
        | awk -v kept="$OUT/check/kept.txt" '
            BEGIN { while ((getline l < kept) > 0) keep[l] = 1 }
            /^[0-9a-f]+ <.*>:$/ { f = substr($0, index($0, "<") + 1); sub(/>:$/, "", f); next }
            /R_X86_64_/ && /panic|_fail|slice_(start|end)_index|index_order/ {
                s = $NF; sub(/[-+]0x[0-9a-f]+$/, "", s)
                if (f in keep && !((f, s) in seen)) { seen[f, s] = 1; print "  " f "  ->  " s }
            }'
fi

step "3/6 C programs (static and shared)"
for prog in trav_features trav_status trav_run trav_threads; do
    "$CC" "${CFLAGS[@]}" "tests/c/$prog.c" "$OUT/static/libtrav_ffi.a" -Wl,--gc-sections -lm \
        -lpthread -o "$OUT/static/$prog"
    "$CC" "${CFLAGS[@]}" "tests/c/$prog.c" -L"$OUT/shared" -ltrav_ffi \
        -Wl,-rpath,"$OUT/shared" -lm -lpthread -o "$OUT/shared/$prog"
done

step "4/6 valgrind"
if ! command -v valgrind >/dev/null 2>&1; then
    # Not in the base image: a fresh machine installs it (CI runs as root).
    echo "valgrind missing: installing it with apt-get"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq valgrind >/dev/null
fi
"${VALGRIND[@]}" "$OUT/static/trav_status"
"${VALGRIND[@]}" "$OUT/shared/trav_status"
"${VALGRIND[@]}" "$OUT/static/trav_features" "$SCAN" "$OUT/features_c.f32"
"${VALGRIND[@]}" "$OUT/shared/trav_features" "$SCAN" "$OUT/features_c_shared.f32" >/dev/null
cmp "$OUT/features_c.f32" "$OUT/features_c_shared.f32"
echo "static and shared libraries agree"
# The first 3,000 points (48,000 bytes) of the scan.
CROP=$OUT/crop3000.bin
head -c 48000 "$SCAN" >"$CROP"
"${VALGRIND[@]}" "$OUT/static/trav_run" "$CROP" "$OUT/labels_crop_c.u8"
"$OUT/shared/trav_run" "$CROP" "$OUT/labels_crop_c_shared.u8" >/dev/null
cmp "$OUT/labels_crop_c.u8" "$OUT/labels_crop_c_shared.u8"
echo "trav_run: valgrind clean on $(($(stat -c %s "$CROP") / 16)) points; static and shared agree"
# Two engines on two pthreads against serial runs: natively on 8 rotated frames (the threads
# in opposite orders, really concurrent), under valgrind on 1 (valgrind runs the threads one
# at a time anyway, so it checks the memory of the two-engine path, not the concurrency; each
# frame costs about 45 s there). The crop's first 3,000 points either way.
"$OUT/static/trav_threads" "$CROP" 8
"${VALGRIND[@]}" "$OUT/shared/trav_threads" "$CROP" 1
# The same crop through `trav infer`: the valgrind-checked run's labels must equal its own.
"$OUT/static/trav_run" "$CROP" /dev/null >"$OUT/trav_run_crop.log"
THR_CROP=$(sed -n 's/.*(u8 \([0-9]*\)).*/\1/p' "$OUT/trav_run_crop.log" | head -n 1)
cargo run -q -p trav-host --release --bin trav -- infer "$CROP" --out "$OUT/infer_crop.npy" \
    >"$OUT/trav_infer_crop.log" 2>&1 || { cat "$OUT/trav_infer_crop.log"; echo "ffi-check: \`trav infer\` failed" >&2; exit 1; }
python3 scripts/ffi_compare_labels.py "$OUT/infer_crop.npy" "$OUT/labels_crop_c.u8" "$THR_CROP"

step "5/6 C features vs trav features"
rm -f "$OUT/features_rust.npy"
if cargo run -q -p trav-host --release --bin trav -- features "$SCAN" --out "$OUT/features_rust.npy" \
    >"$OUT/trav_features.log" 2>&1; then
    python3 - "$OUT/features_rust.npy" "$OUT/features_c.f32" <<'PY'
import ast, math, struct, sys
npy, raw = sys.argv[1], sys.argv[2]
b = open(npy, "rb").read()
if b[:6] != b"\x93NUMPY":
    sys.exit(f"{npy}: not a .npy file")
major = b[6]
if major == 1:
    (hlen,), start = struct.unpack("<H", b[8:10]), 10
else:
    (hlen,), start = struct.unpack("<I", b[8:12]), 12
header = ast.literal_eval(b[start:start + hlen].decode("latin1"))
payload = b[start + hlen:]
if header["descr"] != "<f4" or header["fortran_order"] or len(header["shape"]) != 2 \
        or header["shape"][1] != 2:
    sys.exit(f"{npy}: expected a C-order N x 2 <f4 array, got {header}")
c = open(raw, "rb").read()
n = header["shape"][0]
if len(c) != len(payload) or len(c) != 8 * n:
    sys.exit(f"sizes differ: C {len(c)} bytes, npy payload {len(payload)} bytes ({n} rows)")
if c == payload:
    print(f"identical: {n} rows, {len(c)} bytes")
    sys.exit(0)
a = struct.unpack(f"<{2 * n}f", payload)
d = struct.unpack(f"<{2 * n}f", c)
bad = [i for i in range(2 * n) if not (a[i] == d[i] or (math.isnan(a[i]) and math.isnan(d[i])))]
worst = max((abs(a[i] - d[i]) for i in bad if not (math.isnan(a[i]) or math.isnan(d[i]))),
            default=float("nan"))
sys.exit(f"features differ in {len(bad)} of {2 * n} values (first at {bad[:5]}, "
         f"max |diff| {worst})")
PY
elif grep -q "not implemented" "$OUT/trav_features.log"; then
    echo "SKIP: \`trav features\` is not implemented yet (ffi unit tests compare the ABI with"
    echo "      trav_core on the same scan instead)"
else
    cat "$OUT/trav_features.log"
    echo "ffi-check: \`trav features\` failed" >&2
    exit 1
fi

step "6/6 C trav_engine_run vs trav infer (whole scan, native)"
"$OUT/static/trav_run" "$SCAN" "$OUT/labels_c.u8" | tee "$OUT/trav_run.log"
THR_U8=$(sed -n 's/.*(u8 \([0-9]*\)).*/\1/p' "$OUT/trav_run.log" | head -n 1)
rm -f "$OUT/infer_rust.npy"
cargo run -q -p trav-host --release --bin trav -- infer "$SCAN" --out "$OUT/infer_rust.npy" \
    >"$OUT/trav_infer.log" 2>&1 || { cat "$OUT/trav_infer.log"; echo "ffi-check: \`trav infer\` failed" >&2; exit 1; }
python3 scripts/ffi_compare_labels.py "$OUT/infer_rust.npy" "$OUT/labels_c.u8" "$THR_U8"

if [ "$PANIC_FREE" != 1 ]; then
    printf '\nffi-check: FAILED (reachable panic, see step 1)\n' >&2
    exit 1
fi
printf '\nffi-check: ok\n'
