//! Links Embree 3 only when the `embree` feature is on, so the default build needs no system library.

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    if std::env::var_os("CARGO_FEATURE_EMBREE").is_some() {
        println!("cargo:rustc-link-lib=dylib=embree3");
    }
}
