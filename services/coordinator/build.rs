//! Rebuild when the embedded dashboard changes (include_dir does not track files itself).
fn main() {
    println!("cargo:rerun-if-changed=../../dashboard");
}
