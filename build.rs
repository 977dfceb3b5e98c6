//! Embeds an rpath to libtorch's `lib/` so `hnet` runs without `LD_LIBRARY_PATH`, and records
//! which libtorch that is for `hnet --version`. The folder comes from `LIBTORCH` (set by
//! `scripts/setup.sh` through the Makefile).
fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    let mut version = "unknown libtorch (LIBTORCH was not set at build time)".to_string();
    if let Ok(root) = std::env::var("LIBTORCH") {
        let lib = std::path::Path::new(&root).join("lib");
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
        // PyPI's torch wheel says its version in torch/version.py: `__version__ = '2.13.0+cpu'`.
        let file = std::path::Path::new(&root).join("version.py");
        println!("cargo:rerun-if-changed={}", file.display());
        let number = std::fs::read_to_string(&file).ok().and_then(|text| {
            let line = text.lines().find(|l| l.starts_with("__version__"))?.to_string();
            Some(line.split(['\'', '"']).nth(1)?.to_string())
        });
        version = format!("libtorch {} at {}", number.as_deref().unwrap_or("(version unknown)"), lib.display());
    }
    println!("cargo:rustc-env=HNET_LIBTORCH={version}");
}
