//! `ffi/include/trav.h` is what cbindgen generates from `ffi/src` with `ffi/cbindgen.toml`.
//!
//! The header is committed (firmware builds use it without Rust); this test fails when it is
//! stale. `TRAV_BLESS=1 cargo test -p trav-tests --test suite ffi_header_fresh` rewrites it.
//! cbindgen is used as a library (no pinned CLI to install); it parses the ffi sources, it
//! does not depend on the `trav-ffi` crate.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: fail loudly

use std::fs;

fn generate() -> String {
    let ffi = trav_tests::repo_root().join("ffi");
    let config = cbindgen::Config::from_file(ffi.join("cbindgen.toml")).expect("ffi/cbindgen.toml");
    let bindings = cbindgen::Builder::new()
        .with_crate(&ffi)
        .with_config(config)
        .generate()
        .expect("cbindgen generates the header");
    let mut out = Vec::new();
    bindings.write(&mut out);
    String::from_utf8(out).expect("header is UTF-8")
}

#[test]
fn ffi_header_is_fresh() {
    let path = trav_tests::repo_root().join("ffi/include/trav.h");
    let fresh = generate();
    if std::env::var("TRAV_BLESS").is_ok_and(|v| v == "1") {
        fs::write(&path, &fresh).expect("write ffi/include/trav.h");
        return;
    }
    let committed = fs::read_to_string(&path).unwrap_or_default();
    if committed != fresh {
        let line = committed
            .lines()
            .zip(fresh.lines())
            .position(|(a, b)| a != b);
        let at = line.unwrap_or_else(|| committed.lines().count().min(fresh.lines().count()));
        panic!(
            "ffi/include/trav.h is stale (first difference at line {}: committed {:?}, \
             generated {:?}); regenerate with TRAV_BLESS=1 cargo test -p trav-tests --test suite \
             ffi_header_fresh",
            at + 1,
            committed.lines().nth(at),
            fresh.lines().nth(at),
        );
    }
}

#[test]
fn header_declares_the_abi() {
    let h = generate();
    for name in [
        "#define TRAV_ABI_VERSION",
        "#define TRAV_WORKSPACE_ALIGN 16",
        "#define TRAV_LEVELS 5",
        "TRAV_STATUS_OK = 0",
        "TRAV_STATUS_ERR_NULL = -1",
        "TRAV_STATUS_ERR_MODEL_UNAVAILABLE = -12",
        "typedef int32_t trav_status;",
        "typedef struct trav_engine trav_engine;",
        "size_t trav_workspace_size(const struct trav_capacities *capacities);",
        "const char *trav_status_str(int32_t status);",
        "uint32_t trav_abi_version(void);",
        "trav_settings trav_settings_default(void);",
    ] {
        assert!(h.contains(name), "trav.h lacks `{name}`");
    }
    // The network call and the model description (ABI 1.1).
    assert!(
        h.contains("trav_status trav_engine_run(")
            && h.contains("trav_status trav_model_info_get("),
        "trav_engine_run / trav_model_info_get are not declared"
    );
    assert!(!h.contains("usize"), "a Rust type leaked into the header");
}
