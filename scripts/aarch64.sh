#!/usr/bin/env bash
# trav for aarch64, built and tested on an x86-64 Debian/Ubuntu machine (issue 24).
#
# A Debian trixie chroot (amd64 + arm64 multi-arch; /var/cache/trav-aarch64/chroot, or
# $TRAV_AARCH64_CHROOT; linked from the git-ignored `.aarch64/`, which also keeps the logs)
# holds the cross toolchain: rustc / cargo / libstd-rust-dev:arm64 from trixie-backports (trixie's own
# rustc is too old for this workspace), gcc-aarch64-linux-gnu and qemu-user (whose CPU
# models select the kernel paths: cortex-a53 = NEON, cortex-a76 / neoverse-n1 = dot product,
# neoverse-n2 / max = i8mm). The repository is bind-mounted inside it at its own path; the
# aarch64 build has its own target dir (/build/target in the chroot, never the repository's
# target/).
#
#   bash scripts/aarch64.sh setup              create / update the chroot (idempotent)
#   bash scripts/aarch64.sh test               spec, kernels-simd, core, ffi suites under qemu,
#                                              once per CPU model with a different kernel path,
#                                              then the C library + tests/c/trav_run.c and
#                                              the fuzz corpora's replay on each model
#   bash scripts/aarch64.sh ci                 the CI subset (every kernel path's bit tests,
#                                              the core's tests, one whole-network bit test on
#                                              the dot-product path)
#   bash scripts/aarch64.sh run -- ARGS...     the `trav` CLI for aarch64 under qemu
#                                              (QEMU_CPU picks the model, default cortex-a76;
#                                              paths relative to the repository root work)
#   bash scripts/aarch64.sh same-bits [SCAN..] `trav infer` on aarch64 (every path) vs x86:
#                                              byte-identical .npy
#   bash scripts/aarch64.sh ffi                the C library for aarch64: no-panic link check,
#                                              tests/c/trav_run.c under qemu vs x86 `trav infer`
#   bash scripts/aarch64.sh fuzz-replay        the fuzz corpora's stable replay (fuzz_replay)
#                                              on each CPU model (every aarch64 kernel path
#                                              in the `differential` corpus)
#   bash scripts/aarch64.sh cargo ARGS...      cargo in the chroot (add --target aarch64-...)
#   bash scripts/aarch64.sh exec CMD...        a command in the chroot, in the repository
#                                              (`trav-qemu PROG` runs an aarch64 program)
#   bash scripts/aarch64.sh target-dir         the aarch64 target dir, as the host sees it
#   bash scripts/aarch64.sh shell              a shell in the chroot, in the repository
#
# Needs root (chroot, mount --bind) and the Debian package archive (mmdebstrap is installed
# with apt-get when missing). Invocations are serialised with a lock per chroot; the bind
# mounts (/proc, /dev, the repository) are undone on exit. To start afresh, remove the chroot
# when no command runs, with `rm -rf --one-file-system` (it never crosses into a mount).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
BASE=$ROOT/.aarch64
# The chroot lives outside the working tree (1.5 GB of Debian files, /proc and the bind
# mounts while a command runs: a `grep -r` over the repository must not walk into them);
# `.aarch64/chroot` links to it.
CH=${TRAV_AARCH64_CHROOT:-/var/cache/trav-aarch64/chroot}
STAMP_WANT="trav-aarch64 v2: trixie + trixie-backports rustc, clippy"
NICE=(nice -n "${AARCH64_NICE:-10}")
TRIPLE=aarch64-unknown-linux-gnu
# CPU models with different kernel paths (qemu's names): NEON only, dot product, i8mm.
read -r -a CPUS <<<"${AARCH64_CPUS:-cortex-a53 cortex-a76 neoverse-n2}"
# The host's view of the chroot's target dir, and the chroot's.
A64_TARGET=/build/target
HOST_A64_TARGET=$CH$A64_TARGET
LOGS=${TRAV_AARCH64_LOGS:-$BASE/logs}

log() { printf '\n== aarch64: %s\n' "$*" >&2; }
die() { printf 'aarch64: %s\n' "$*" >&2; exit 1; }

setup() {
    if [ -f "$CH/.trav-ready" ] && [ "$(cat "$CH/.trav-ready")" = "$STAMP_WANT" ]; then
        return 0
    fi
    local t0=$SECONDS
    [ "$(id -u)" = 0 ] || die "setup needs root (mmdebstrap, chroot, mount --bind)"
    if ! command -v mmdebstrap >/dev/null; then
        log "installing mmdebstrap on the host"
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends mmdebstrap
    fi
    mkdir -p "$(dirname "$CH")"
    if [ ! -x "$CH/usr/bin/apt-get" ]; then
        log "creating the trixie chroot (mmdebstrap) in $CH"
        rm -rf --one-file-system "$CH.tmp"
        mmdebstrap --variant=apt --architectures=amd64,arm64 \
            --include=ca-certificates,gcc-aarch64-linux-gnu,libc6-dev-arm64-cross,qemu-user,gcc,libc6-dev,python3 \
            trixie "$CH.tmp"
        mv "$CH.tmp" "$CH"
    fi
    # trixie-backports, from the same archive as the chroot's own sources.
    if [ ! -s "$CH/etc/apt/sources.list.d/backports.list" ]; then
        sed -n 's/^\(deb .*\) trixie \(.*\)$/\1 trixie-backports \2/p' "$CH/etc/apt/sources.list" \
            >"$CH/etc/apt/sources.list.d/backports.list"
        [ -s "$CH/etc/apt/sources.list.d/backports.list" ] || die "no trixie line in the chroot's sources"
    fi
    cp /etc/ssl/certs/ca-certificates.crt "$CH/etc/ssl/certs/ca-certificates.crt"
    cp /etc/resolv.conf "$CH/etc/resolv.conf" 2>/dev/null || true
    mounts
    log "rustc, cargo, libstd-rust-dev:arm64 from trixie-backports"
    in_chroot sh -c 'apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -q \
        --no-install-recommends -t trixie-backports rustc cargo rust-clippy libstd-rust-dev libstd-rust-dev:arm64'
    mkdir -p "$CH/root/.cargo"
    cat >"$CH/root/.cargo/config.toml" <<CFG
[target.$TRIPLE]
linker = "aarch64-linux-gnu-gcc"
runner = ["/usr/local/bin/trav-qemu"]
CFG
    # The runner: qemu with the CPU model from QEMU_CPU (default cortex-a76).
    cat >"$CH/usr/local/bin/trav-qemu" <<'RUN'
#!/bin/sh
exec qemu-aarch64 -cpu "${QEMU_CPU:-cortex-a76}" -L /usr/aarch64-linux-gnu "$@"
RUN
    chmod +x "$CH/usr/local/bin/trav-qemu"
    echo "$STAMP_WANT" >"$CH/.trav-ready"
    log "chroot ready in $((SECONDS - t0)) s: $(in_chroot rustc --version)"
}

# /proc, /dev and the repository (at its own path, so absolute and relative paths both
# work) inside the chroot, for the duration of this command.
MOUNTED=()
mounts() {
    [ ${#MOUNTED[@]} -gt 0 ] && return 0
    mkdir -p "$CH$ROOT" "$CH/proc" "$CH/dev" "$CH/build"
    mountpoint -q "$CH/proc" || { mount -t proc proc "$CH/proc"; MOUNTED+=("$CH/proc"); }
    mountpoint -q "$CH/dev" || { mount --bind /dev "$CH/dev"; MOUNTED+=("$CH/dev"); }
    mountpoint -q "$CH$ROOT" || { mount --bind "$ROOT" "$CH$ROOT"; MOUNTED+=("$CH$ROOT"); }
}
unmounts() {
    local m
    for m in "${MOUNTED[@]}"; do umount "$m" 2>/dev/null || umount -l "$m" || true; done
    MOUNTED=()
}
trap unmounts EXIT

in_chroot() {
    chroot "$CH" /usr/bin/env -i HOME=/root PATH=/usr/local/bin:/usr/bin:/bin \
        CARGO_TARGET_DIR=$A64_TARGET CARGO_TERM_COLOR=never CARGO_PROFILE_RELEASE_DEBUG=0 \
        QEMU_CPU="${QEMU_CPU:-cortex-a76}" ${TRAV_MODEL:+TRAV_MODEL=$TRAV_MODEL} "$@"
}
# cargo in the chroot, in the repository, niced.
cargo_a64() { in_chroot sh -c "cd $(printf '%q' "$ROOT") && exec ${NICE[*]} cargo $(printf '%q ' "$@")"; }
# A command in the chroot, in the repository.
run_a64() { in_chroot sh -c "cd $(printf '%q' "$ROOT") && exec $(printf '%q ' "$@")"; }

# The summary of one suite's log: results, failures, which kernel paths ran and which not.
summarise() {
    local f=$1
    grep -E '^test result|FAILED|panicked' "$f" | sort | uniq -c | sed 's/^/    /' || true
    local det skipped
    det=$(sed -n 's/.*detected: \([a-z0-9-]*\).*/\1/p' "$f" | sort -u | tr '\n' ' ')
    skipped=$(sed -n 's/.*SKIPPED: the \([a-z0-9-]*\) kernels.*/\1/p' "$f" | sort -u | tr '\n' ' ')
    echo "    detected: ${det:-?}; skipped (not on this CPU): ${skipped:-none}"
}

# Builds the test binaries of `PKGS` once (cargo test --no-run) and records their paths:
# every CPU model then runs the same binaries under qemu (no rebuild per model).
PKGS=(-p trav-spec -p trav-kernels-simd -p trav-core -p trav-ffi)
declare -A BIN
build_tests() {
    log "building the test suites for $TRIPLE"
    local f=$LOGS/build-tests.log
    cargo_a64 test --release --target $TRIPLE --features trav-core/simd --no-run "${PKGS[@]}" 2>&1 \
        | tee "$f" | grep -vE '^\s+(Compiling|Downloaded|Downloading)' || true
    local line name path
    while read -r line; do
        path=$(sed -n 's/.*(\(.*\))$/\1/p' <<<"$line")
        name=$(basename "$path" | sed 's/-[0-9a-f]*$//')
        [ -n "$path" ] && BIN[$name]=$path
    done < <(grep -E '^\s+Executable unittests' "$f")
    for name in trav_spec trav_kernels_simd trav_core trav_ffi; do
        [ -n "${BIN[$name]:-}" ] || die "no test binary for $name (see ${f#"$ROOT"/})"
    done
}

# One crate's test binary on one CPU model (args: cpu crate [filters...]); stderr kept (the
# kernel tests name the paths they skipped), then the path report.
suite() {
    local cpu=$1 name=$2; shift 2
    local f=$LOGS/$name-$cpu.log t0=$SECONDS rc=0
    QEMU_CPU=$cpu run_a64 trav-qemu "${BIN[$name]}" --nocapture --test-threads 2 "$@" >"$f" 2>&1 || rc=$?
    printf '    %-18s %-12s %4d s  %s\n' "$name" "$cpu" $((SECONDS - t0)) \
        "$(grep -E '^test result' "$f" | tail -n 1)"
    local det skipped
    # (two test threads interleave their stderr: match the known path names only)
    local names='portable|avx2|avx-vnni|avx512-vnni|neon|neon-dot|neon-i8mm'
    det=$(grep -oE "detected: ($names)" "$f" | sed 's/detected: //' | sort -u | tr '\n' ' ' || true)
    skipped=$(grep -oE "SKIPPED: the ($names)" "$f" | sed 's/SKIPPED: the //' | sort -u | tr '\n' ' ' || true)
    [ -z "$det$skipped" ] || echo "      paths: detected ${det:-(not reported)}; skipped ${skipped:-none}"
    [ $rc = 0 ] || { grep -E 'FAILED|panicked' "$f" | head -n 20; die "$name failed on $cpu (exit $rc, log ${f#"$ROOT"/})"; }
}

# The stable replay of the fuzz corpora (tests/tests/suite/fuzz_replay.rs) on each CPU model:
# the `differential` corpus through every aarch64 kernel path the model has, the geometry
# corpora through the core and the C boundary.
# Built once (cargo test --no-run), then run by `suite` on every model like the crates' tests.
fuzz_replay() {
    log "building the trav-tests suite for $TRIPLE"
    local f=$LOGS/build-suite.log cpu
    cargo_a64 test --release --target $TRIPLE --test suite --no-run -p trav-tests 2>&1 \
        | tee "$f" | grep -vE '^\s+(Compiling|Downloaded|Downloading)' || true
    BIN[suite]=$(sed -n 's/^\s*Executable tests\/suite[^ ]* (\(.*\))$/\1/p' "$f" | tail -n 1)
    [ -n "${BIN[suite]}" ] || die "no test binary for trav-tests' suite (see ${f#"$ROOT"/})"
    log "the fuzz corpora replayed (fuzz_replay)"
    for cpu in "${CPUS[@]}"; do suite "$cpu" suite fuzz_replay; done
}

# The x86 `trav` (the reference binary of the byte-identity checks).
x86_trav() {
    local t=${CARGO_TARGET_DIR:-$ROOT/target}/release/trav
    [ -x "$t" ] || cargo build -q --release -p trav-host --bin trav >&2
    echo "$t"
}

# `trav infer` for aarch64 on each path against x86 on the bundled scans: byte-identical .npy.
same_bits() {
    local scans=("$@")
    [ ${#scans[@]} -gt 0 ] || scans=(data/semantickitti/sequences/00/velodyne/000000.bin
        data/rellis3d/00000/os1_cloud_node_kitti_bin/000104.bin data/ouster/os1-64_frame0.bin)
    local out=$BASE/same-bits t86 fails=0
    mkdir -p "$out"
    t86=$(x86_trav)
    log "building trav for aarch64"
    cargo_a64 build --release --target $TRIPLE -p trav-host --bin trav
    for scan in "${scans[@]}"; do
        local b
        b=$(basename "$scan" .bin)
        "$t86" infer "$scan" --out "$out/$b-x86.npy" >/dev/null
        for isa in portable neon neon-dot neon-i8mm; do
            local t0=$SECONDS
            QEMU_CPU=max run_a64 trav-qemu "$A64_TARGET/$TRIPLE/release/trav" infer "$scan" \
                --out "$out/$b-$isa.npy" --isa "$isa" >"$out/$b-$isa.log" 2>&1 \
                || { cat "$out/$b-$isa.log"; die "trav infer failed ($isa, $scan)"; }
            if cmp -s "$out/$b-x86.npy" "$out/$b-$isa.npy"; then
                echo "    identical: $scan, aarch64 $isa vs x86 ($((SECONDS - t0)) s under qemu)"
            else
                echo "    DIFFERENT: $scan, aarch64 $isa vs x86"
                fails=1
            fi
        done
    done
    [ $fails = 0 ] || die "aarch64 and x86 outputs differ"
}

# The C library for aarch64: the no-panic link check, static + shared libraries, the C
# programs cross-compiled, and trav_run under qemu (dot-product path) against x86 `trav
# infer`'s labels on the bundled scan.
ffi_check() {
    local scan=${1:-data/semantickitti/sequences/00/velodyne/000000.bin}
    local out=$BASE/ffi host_out ch_out=/build/ffi-out cc=aarch64-linux-gnu-gcc
    host_out=$CH$ch_out
    mkdir -p "$host_out/check" "$host_out/static" "$host_out/shared" "$out"
    local abort=(--config 'profile.release.panic="abort"')
    local ffi_env=(env CARGO_TARGET_DIR=/build/ffi-build)
    local rel=/build/ffi-build/$TRIPLE/release
    local cflags="-std=c11 -Wall -Wextra -Werror -O2 -I$ROOT/ffi/include"
    log "ffi 1/4: no_std gate + no-panic link check (aarch64)"
    in_chroot sh -c "cd $ROOT && ${ffi_env[*]} ${NICE[*]} cargo rustc -p trav-ffi --release --lib \
        --target $TRIPLE --crate-type staticlib --features panic-link-check $(printf '%q ' "${abort[@]}")"
    run_a64 cp "$rel/libtrav_ffi.a" "$ch_out/check/"
    local prog
    for prog in trav_features trav_status trav_run; do
        run_a64 $cc $cflags -c "tests/c/$prog.c" -o "$ch_out/check/$prog.o"
        run_a64 $cc "$ch_out/check/$prog.o" "$ch_out/check/libtrav_ffi.a" -Wl,--gc-sections -lm \
            -o "$ch_out/check/$prog" || die "a panic is reachable from the C ABI on aarch64 ($prog)"
    done
    echo "    linked: no reachable panic"
    log "ffi 2/4: static and shared libraries, C programs"
    in_chroot sh -c "cd $ROOT && ${ffi_env[*]} ${NICE[*]} cargo rustc -p trav-ffi --release --lib \
        --target $TRIPLE --crate-type staticlib,cdylib $(printf '%q ' "${abort[@]}")"
    run_a64 cp "$rel/libtrav_ffi.a" "$ch_out/static/"
    run_a64 cp "$rel/libtrav_ffi.so" "$ch_out/shared/"
    for prog in trav_status trav_run; do
        run_a64 $cc $cflags "tests/c/$prog.c" "$ch_out/static/libtrav_ffi.a" -Wl,--gc-sections \
            -lm -lpthread -o "$ch_out/static/$prog"
        run_a64 $cc $cflags "tests/c/$prog.c" -L"$ch_out/shared" -ltrav_ffi -lm -lpthread \
            -o "$ch_out/shared/$prog"
    done
    log "ffi 3/4: trav_status under qemu (static, shared), every CPU model"
    local cpu
    for cpu in "${CPUS[@]}"; do
        QEMU_CPU=$cpu run_a64 trav-qemu "$ch_out/static/trav_status" >"$out/trav_status-$cpu.log" 2>&1 \
            || { tail -n 20 "$out/trav_status-$cpu.log"; die "trav_status failed on $cpu"; }
        QEMU_CPU=$cpu in_chroot env LD_LIBRARY_PATH="$ch_out/shared" trav-qemu \
            "$ch_out/shared/trav_status" >/dev/null 2>&1 || die "trav_status (shared) failed on $cpu"
        echo "    $cpu: ok ($(grep -c 'not supported' "$out/trav_status-$cpu.log" || true) paths not on this CPU)"
    done
    log "ffi 4/4: trav_run (aarch64, cortex-a76) vs x86 trav infer on $scan"
    QEMU_CPU=cortex-a76 run_a64 trav-qemu "$ch_out/static/trav_run" "$scan" "$ch_out/labels.u8" \
        | tee "$out/trav_run.log"
    local thr t86
    thr=$(sed -n 's/.*(u8 \([0-9]*\)).*/\1/p' "$out/trav_run.log" | head -n 1)
    t86=$(x86_trav)
    "$t86" infer "$scan" --out "$out/infer_x86.npy" >/dev/null
    python3 scripts/ffi_compare_labels.py "$out/infer_x86.npy" "$host_out/labels.u8" "$thr"
}

mkdir -p "$BASE" "$LOGS" "$(dirname "$CH")"
[ -e "$BASE/chroot" ] || ln -sfn "$CH" "$BASE/chroot"
# One command at a time per chroot (a second waits).
exec 9>"$CH.lock"
flock 9

cmd=${1:-test}
shift || true
[ "${1:-}" = -- ] && shift
t_start=$SECONDS
case "$cmd" in
setup) setup ;;
shell) setup; mounts; chroot "$CH" /bin/bash -c "cd $(printf '%q' "$ROOT") && exec bash" ;;
cargo) setup; mounts; cargo_a64 "$@" ;;
exec) setup; mounts; run_a64 "$@" ;;
target-dir) echo "$HOST_A64_TARGET"; exit 0 ;;
run)
    setup; mounts
    cargo_a64 build -q --release --target $TRIPLE -p trav-host --bin trav
    QEMU_CPU=${QEMU_CPU:-cortex-a76} run_a64 trav-qemu "$A64_TARGET/$TRIPLE/release/trav" "$@"
    ;;
test)
    setup; mounts
    build_tests
    for cpu in "${CPUS[@]}"; do
        log "every suite on $cpu"
        for name in trav_spec trav_kernels_simd trav_core trav_ffi; do suite "$cpu" $name; done
    done
    ffi_check
    fuzz_replay
    # AARCH64_SAME_BITS=0 leaves the byte-identity runs (12 CLI runs under qemu) to
    # `same-bits`.
    [ "${AARCH64_SAME_BITS:-1}" = 0 ] || same_bits "$@"
    ;;
ci)
    # What CI runs: every kernel path's bit tests (kernels-simd, the core's kernel proptests:
    # all three CPU models), the core's whole suite, and one whole-network bit test through
    # the C ABI on the dot-product and i8mm paths.
    setup; mounts
    build_tests
    log "the CI subset"
    suite cortex-a76 trav_spec
    for cpu in "${CPUS[@]}"; do
        suite "$cpu" trav_kernels_simd
        suite "$cpu" trav_core
    done
    suite cortex-a76 trav_ffi engine_run_gives_the_same_bits_on_every_isa
    ;;
same-bits) setup; mounts; same_bits "$@" ;;
ffi) setup; mounts; ffi_check "$@" ;;
fuzz-replay) setup; mounts; fuzz_replay ;;
*) echo "usage: scripts/aarch64.sh setup|test|ci|run -- ARGS|same-bits [SCAN..]|ffi [SCAN]|fuzz-replay|cargo ARGS|exec CMD|target-dir|shell" >&2; exit 2 ;;
esac
log "$cmd: done in $((SECONDS - t_start)) s"
