//! Embeds an rpath to libtorch's `lib/` so `hnet` runs without `LD_LIBRARY_PATH`.
//! The folder comes from `LIBTORCH` (set by `scripts/setup.sh` through the Makefile).
fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    if let Ok(root) = std::env::var("LIBTORCH") {
        let lib = std::path::Path::new(&root).join("lib");
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
    }
}
