#!/usr/bin/env bash
# Firmware packaging: builds the C libraries of trav-ffi and installs them into a prefix, the
# way a firmware or robot project consumes a C library:
#
#   PREFIX/include/trav.h
#   PREFIX/lib/libtrav_ffi.a             static, no_std (needs only libm)
#   PREFIX/lib/libtrav_ffi.so            shared
#   PREFIX/lib/pkgconfig/trav.pc         pkg-config --cflags --libs trav         (shared)
#   PREFIX/lib/pkgconfig/trav-static.pc  pkg-config --cflags --libs trav-static  (static)
#   PREFIX/lib/cmake/trav/travConfig.cmake (+ travConfigVersion.cmake): find_package(trav)
#                                        gives trav::trav (shared) and trav::trav_static
#   PREFIX/share/trav/examples/trav_hello.c  the example CI builds against the prefix
#
# The libraries are built exactly as scripts/ffi-check.sh builds them (same command, same
# flags, same target dir: running both costs one build): release, `panic = "abort"`, for
# baseline x86-64 (the int8 kernels pick AVX2 / AVX-VNNI / AVX-512 VNNI with cpuid at run
# time) unless TRAV_RUSTFLAGS says otherwise, e.g. a firmware build for one CPU:
#   TRAV_RUSTFLAGS="-C target-cpu=native" bash scripts/package.sh /opt/trav
# (outputs are bit-identical either way).
# A model other than the shipped one is compiled in with TRAV_MODEL=/path/m.safetensors,
# or a model card, TRAV_MODEL=models/minkunet34c_v0.5.json (its weights, calibration, voxel
# size and threshold).
#
# Usage: scripts/package.sh PREFIX [--check] [--target aarch64-unknown-linux-gnu]
#   --check  also compile the example through `pkg-config --cflags --libs` against PREFIX
#            (static and shared) and run both, then through the CMake config (cmake is
#            installed with apt-get when missing and running as root; skipped otherwise).
#   --target aarch64-unknown-linux-gnu: an aarch64 prefix, built in scripts/aarch64.sh's
#            chroot (its cross toolchain); --check then compiles the example with
#            aarch64-linux-gnu-gcc through the prefix's pkg-config flags and runs it under
#            qemu (static and shared; no CMake check). PREFIX must lie inside the
#            repository (the chroot sees only the repository).
# Honours CARGO_TARGET_DIR (default: target) and CC (default: cc).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
usage() { echo "usage: scripts/package.sh PREFIX [--check] [--target aarch64-unknown-linux-gnu]" >&2; exit 2; }
[ $# -ge 1 ] || usage
PREFIX_ARG=$1
shift
CHECK=
CROSS=
while [ $# -gt 0 ]; do
    case "$1" in
    --check) CHECK=--check ;;
    --target) [ "${2:-}" = aarch64-unknown-linux-gnu ] || usage; CROSS=$2; shift ;;
    *) usage ;;
    esac
    shift
done
mkdir -p "$PREFIX_ARG"
PREFIX=$(cd "$PREFIX_ARG" && pwd)
TARGET=${CARGO_TARGET_DIR:-$ROOT/target}
RUSTFLAGS_PKG=${TRAV_RUSTFLAGS:-}
if [ -n "${TRAV_RUSTFLAGS:-}" ]; then
    BUILD_DIR=$TARGET/package-build      # other flags: do not thrash ffi-check's build
else
    BUILD_DIR=$TARGET/ffi-build
fi
CC=${CC:-cc}
VERSION=$(sed -n '/^\[workspace.package\]/,/^\[/s/^version = "\(.*\)"/\1/p' Cargo.toml)
ABI=$(sed -n 's/^#define TRAV_ABI_VERSION 0x\([0-9a-fA-F]*\)u$/\1/p' ffi/include/trav.h)
[ -n "$VERSION" ] && [ -n "$ABI" ] || { echo "package: cannot read the version" >&2; exit 1; }
ABI_MAJOR=$((16#$ABI >> 16))
ABI_MINOR=$((16#$ABI & 0xffff))
step() { printf '\n== package: %s\n' "$*"; }

step "build libtrav_ffi.a / libtrav_ffi.so (release, panic=abort, RUSTFLAGS=${RUSTFLAGS_PKG:-none}${CROSS:+, $CROSS})"
if [ -n "$CROSS" ]; then
    case "$PREFIX/" in "$ROOT"/*) ;; *) echo "package: --target needs PREFIX inside $ROOT" >&2; exit 2 ;; esac
    [ -z "$RUSTFLAGS_PKG" ] || { echo "package: TRAV_RUSTFLAGS is not passed to the aarch64 build" >&2; exit 2; }
    bash scripts/aarch64.sh cargo rustc -p trav-ffi --release --lib --target "$CROSS" \
        --crate-type staticlib,cdylib --config 'profile.release.panic="abort"'
    BUILD_DIR=$(bash scripts/aarch64.sh target-dir)
    LIB_DIR=$BUILD_DIR/$CROSS/release
else
    FLAGS_ENV=()
    [ -n "$RUSTFLAGS_PKG" ] && FLAGS_ENV=(RUSTFLAGS="$RUSTFLAGS_PKG")
    env "${FLAGS_ENV[@]}" CARGO_TARGET_DIR="$BUILD_DIR" \
        cargo rustc -p trav-ffi --release --lib --crate-type staticlib,cdylib \
        --config 'profile.release.panic="abort"'
    LIB_DIR=$BUILD_DIR/release
fi

step "install into $PREFIX"
install -d "$PREFIX/include" "$PREFIX/lib/pkgconfig" "$PREFIX/lib/cmake/trav" \
    "$PREFIX/share/trav/examples"
install -m 644 ffi/include/trav.h "$PREFIX/include/trav.h"
install -m 644 "$LIB_DIR/libtrav_ffi.a" "$PREFIX/lib/libtrav_ffi.a"
install -m 755 "$LIB_DIR/libtrav_ffi.so" "$PREFIX/lib/libtrav_ffi.so"
install -m 644 tests/c/trav_hello.c "$PREFIX/share/trav/examples/trav_hello.c"

# pkg-config: the prefix is written in absolute (as autotools and CMake installs do).
cat >"$PREFIX/lib/pkgconfig/trav.pc" <<EOF
prefix=$PREFIX
includedir=\${prefix}/include
libdir=\${prefix}/lib

Name: trav
Description: LiDAR traversability engine, C ABI $ABI_MAJOR.$ABI_MINOR (shared library)
Version: $VERSION
Cflags: -I\${includedir}
Libs: -L\${libdir} -ltrav_ffi
Libs.private: -lm
EOF
cat >"$PREFIX/lib/pkgconfig/trav-static.pc" <<EOF
prefix=$PREFIX
includedir=\${prefix}/include
libdir=\${prefix}/lib

Name: trav-static
Description: LiDAR traversability engine, C ABI $ABI_MAJOR.$ABI_MINOR (static no_std library, no malloc)
Version: $VERSION
Cflags: -I\${includedir}
Libs: \${libdir}/libtrav_ffi.a -lm
EOF

# CMake: relocatable (paths relative to the config file).
cat >"$PREFIX/lib/cmake/trav/travConfig.cmake" <<'EOF'
# find_package(trav) for the trav C ABI. Imported targets:
#   trav::trav         the shared library libtrav_ffi.so
#   trav::trav_static  the static no_std library libtrav_ffi.a (links libm only)
# Installed by scripts/package.sh; relocatable with its prefix.
get_filename_component(_trav_prefix "${CMAKE_CURRENT_LIST_DIR}/../../.." ABSOLUTE)
if(NOT TARGET trav::trav)
  add_library(trav::trav SHARED IMPORTED)
  set_target_properties(trav::trav PROPERTIES
    IMPORTED_LOCATION "${_trav_prefix}/lib/libtrav_ffi.so"
    IMPORTED_NO_SONAME TRUE
    INTERFACE_INCLUDE_DIRECTORIES "${_trav_prefix}/include")
endif()
if(NOT TARGET trav::trav_static)
  add_library(trav::trav_static STATIC IMPORTED)
  set_target_properties(trav::trav_static PROPERTIES
    IMPORTED_LOCATION "${_trav_prefix}/lib/libtrav_ffi.a"
    INTERFACE_INCLUDE_DIRECTORIES "${_trav_prefix}/include"
    INTERFACE_LINK_LIBRARIES "m")
endif()
set(trav_INCLUDE_DIRS "${_trav_prefix}/include")
set(trav_LIBRARIES trav::trav)
unset(_trav_prefix)
EOF
cat >"$PREFIX/lib/cmake/trav/travConfigVersion.cmake" <<EOF
# Same major version, at least the requested one.
set(PACKAGE_VERSION "$VERSION")
if(PACKAGE_FIND_VERSION VERSION_GREATER PACKAGE_VERSION)
  set(PACKAGE_VERSION_COMPATIBLE FALSE)
else()
  string(REGEX MATCH "^[0-9]+" _trav_major "\${PACKAGE_VERSION}")
  if(PACKAGE_FIND_VERSION_MAJOR STREQUAL _trav_major)
    set(PACKAGE_VERSION_COMPATIBLE TRUE)
  else()
    set(PACKAGE_VERSION_COMPATIBLE FALSE)
  endif()
  if(PACKAGE_FIND_VERSION STREQUAL PACKAGE_VERSION)
    set(PACKAGE_VERSION_EXACT TRUE)
  endif()
endif()
EOF
echo "installed trav $VERSION (C ABI $ABI_MAJOR.$ABI_MINOR${CROSS:+, $CROSS}) into $PREFIX"

[ "$CHECK" = --check ] || exit 0

if [ -n "$CROSS" ]; then
    # The aarch64 prefix: the example through the prefix's pkg-config flags, cross-compiled
    # in the chroot and run under qemu (the .pc files hold the prefix's absolute path, which
    # the chroot sees at the same place).
    step "check ($CROSS): the example through pkg-config, static and shared, under qemu"
    command -v pkg-config >/dev/null 2>&1 || {
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq pkg-config >/dev/null; }
    export PKG_CONFIG_PATH="$PREFIX/lib/pkgconfig"
    ex=$PREFIX/share/trav/examples
    # shellcheck disable=SC2046  # word splitting of pkg-config's flags is intended
    bash scripts/aarch64.sh exec aarch64-linux-gnu-gcc -std=c11 -Wall -Wextra -Werror -O2 \
        "$ex/trav_hello.c" $(pkg-config --cflags --libs trav-static) -o "$ex/hello_static"
    # shellcheck disable=SC2046
    bash scripts/aarch64.sh exec aarch64-linux-gnu-gcc -std=c11 -Wall -Wextra -Werror -O2 \
        "$ex/trav_hello.c" $(pkg-config --cflags --libs trav) -o "$ex/hello_shared"
    bash scripts/aarch64.sh exec trav-qemu "$ex/hello_static" >"$ex/hello_static.log"
    bash scripts/aarch64.sh exec env LD_LIBRARY_PATH="$PREFIX/lib" trav-qemu "$ex/hello_shared" \
        >"$ex/hello_shared.log"
    cmp "$ex/hello_static.log" "$ex/hello_shared.log"
    rm -f "$ex/hello_static" "$ex/hello_shared" "$ex/hello_static.log" "$ex/hello_shared.log"
    echo "aarch64: static and shared builds print the same under qemu"
    exit 0
fi

# A consumer that knows nothing of this repository: only the prefix, through pkg-config.
step "check: the example through pkg-config, static and shared"
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
cp "$PREFIX/share/trav/examples/trav_hello.c" "$WORK/"
if ! command -v pkg-config >/dev/null 2>&1; then
    # Not in every base image: a fresh machine installs it (CI runs as root).
    echo "pkg-config missing: installing it with apt-get"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq pkg-config >/dev/null
fi
export PKG_CONFIG_PATH="$PREFIX/lib/pkgconfig"
[ "$(pkg-config --modversion trav)" = "$VERSION" ]
(
    cd "$WORK"
    # shellcheck disable=SC2046  # word splitting of pkg-config's flags is intended
    "$CC" -std=c11 -Wall -Wextra -Werror -O2 trav_hello.c $(pkg-config --cflags --libs trav-static) \
        -o hello_static
    # shellcheck disable=SC2046
    "$CC" -std=c11 -Wall -Wextra -Werror -O2 trav_hello.c $(pkg-config --cflags --libs trav) \
        -o hello_shared
    ./hello_static
    # The shared build must really load the installed .so (no rpath: the loader path says where).
    # (ldd's output captured first: `ldd | grep -q` can fail under pipefail when grep exits
    # before ldd has written everything, SIGPIPE: a flaky CI failure seen once)
    libs=$(LD_LIBRARY_PATH="$PREFIX/lib" ldd ./hello_shared)
    grep -q "$PREFIX/lib/libtrav_ffi.so" <<<"$libs"
    LD_LIBRARY_PATH="$PREFIX/lib" ./hello_shared >hello_shared.log
    ./hello_static >hello_static.log
    cmp hello_static.log hello_shared.log
    echo "static and shared builds print the same"
    if [ -z "${TRAV_MODEL:-}" ]; then
        # The shipped model on the synthetic scene: the floor is traversable, the wall is not
        # (its lowest row, on the floor, may be).
        floor=$(sed -n 's/^floor: \([0-9]*\) of \([0-9]*\) .*/\1 \2/p' hello_static.log)
        wall=$(sed -n 's/^wall:  \([0-9]*\) of \([0-9]*\) .*/\1 \2/p' hello_static.log)
        read -r ft fn <<<"$floor"
        read -r wt wn <<<"$wall"
        [ $((100 * ft)) -ge $((99 * fn)) ] || { echo "package: floor $ft of $fn traversable" >&2; exit 1; }
        [ $((100 * wt)) -le $((10 * wn)) ] || { echo "package: wall $wt of $wn traversable" >&2; exit 1; }
        echo "shipped model: floor traversable, wall not"
    fi
)

if ! command -v cmake >/dev/null 2>&1 && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    # Not in the base image: a fresh machine installs it (CI runs as root), as for valgrind.
    echo "cmake missing: installing it with apt-get"
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq cmake >/dev/null) ||
        echo "cmake could not be installed"
fi
if command -v cmake >/dev/null 2>&1; then
    step "check: the example through find_package(trav) (cmake)"
    mkdir -p "$WORK/cmake"
    cat >"$WORK/cmake/CMakeLists.txt" <<'EOF'
cmake_minimum_required(VERSION 3.13)
project(trav_hello C)
find_package(trav 0.1 REQUIRED CONFIG)
add_executable(trav_hello_static trav_hello.c)
target_link_libraries(trav_hello_static PRIVATE trav::trav_static)
add_executable(trav_hello_shared trav_hello.c)
target_link_libraries(trav_hello_shared PRIVATE trav::trav)
EOF
    cp "$WORK/trav_hello.c" "$WORK/cmake/"
    cmake -S "$WORK/cmake" -B "$WORK/cmake/build" -DCMAKE_PREFIX_PATH="$PREFIX" >/dev/null
    cmake --build "$WORK/cmake/build" >/dev/null
    "$WORK/cmake/build/trav_hello_static" >"$WORK/cmake_static.log"
    LD_LIBRARY_PATH="$PREFIX/lib" "$WORK/cmake/build/trav_hello_shared" >"$WORK/cmake_shared.log"
    cmp "$WORK/cmake_static.log" "$WORK/hello_static.log"
    cmp "$WORK/cmake_shared.log" "$WORK/hello_static.log"
    echo "cmake builds (static and shared) print the same as the pkg-config ones"
else
    echo "SKIP: cmake not installed, travConfig.cmake not exercised"
fi
printf '\npackage: ok\n'
