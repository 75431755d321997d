//! Lets the trainer's binaries and tests find libtorch at run time: the
//! libraries live in the PyPI torch wheel that `scripts/python-env` installs
//! (`LIBTORCH` points at it, as torch-sys requires), so their directory is
//! written into the executables' run path. The wheel's own libraries find
//! their CUDA stubs (`nvidia/cu13/lib`) through their own run paths.

fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    if let Ok(root) = std::env::var("LIBTORCH") {
        let lib = std::path::Path::new(&root).join("lib");
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
    }
}
