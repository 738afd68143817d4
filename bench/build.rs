// Gives this package's binaries and tests a RUNPATH to libtorch, so they run without
// LD_LIBRARY_PATH. torch-sys publishes the folder as DEP_TCH_LIBTORCH_LIB (links = "tch").
fn main() {
    if let Ok(dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
