//! Which libtorch device a learner runs on.
//!
//! Why the explicit load: the linker drops `libtorch_cuda.so` from our binaries (nothing
//! in them names a symbol of it, and Rust links with `--as-needed`), and without it
//! libtorch has no CUDA backend, so `tch::Cuda::is_available()` is false even on a
//! machine with a GPU. Loading it with `dlopen(RTLD_GLOBAL)` runs its registration, as
//! Python's `import torch` does. It is loaded only when `device = "cuda"` is asked for,
//! so CPU runs do not map the CUDA libraries at all.

use std::ffi::CString;

use protocol::config::ComputeDevice;
use tch::Device;

/// libtorch's lib folder at build time (torch-sys's `DEP_TCH_LIBTORCH_LIB`), if known.
const LIBTORCH_LIB: Option<&str> = option_env!("PDC_LIBTORCH_LIB");

/// The device for `learn.device`: `cpu`, or `cuda`, which is GPU 0 where libtorch sees a
/// CUDA device and the CPU otherwise. The second value says why a `cuda` request runs
/// on the CPU (for the caller's log).
pub fn select(requested: ComputeDevice) -> (Device, Option<String>) {
    if requested != ComputeDevice::Cuda {
        return (Device::Cpu, None);
    }
    if let Err(why) = load_cuda_backend() {
        return (Device::Cpu, Some(why.to_string()));
    }
    if tch::Cuda::is_available() {
        (Device::Cuda(0), None)
    } else {
        let why = "libtorch's CUDA backend is loaded but sees no CUDA device".to_string();
        (Device::Cpu, Some(why))
    }
}

/// Loads `libtorch_cuda.so` into the process (idempotent), from the build-time libtorch
/// folder first, then the loader's search path (our binaries' RUNPATH). It must come
/// before anything asks libtorch about CUDA: libtorch looks its CUDA hooks up once and
/// keeps the answer.
pub fn load_cuda_backend() -> Result<(), CudaBackendMissing> {
    let mut tried = Vec::new();
    let candidates = LIBTORCH_LIB
        .map(|dir| format!("{dir}/libtorch_cuda.so"))
        .into_iter()
        .chain(["libtorch_cuda.so".to_string()]);
    for candidate in candidates {
        let name = CString::new(candidate.clone()).expect("no NUL in a path");
        // SAFETY: dlopen with a valid C string; the handle is deliberately kept open for
        // the life of the process (the backend must stay registered).
        let handle = unsafe { libc::dlopen(name.as_ptr(), libc::RTLD_NOW | libc::RTLD_GLOBAL) };
        if !handle.is_null() {
            return Ok(());
        }
        // SAFETY: dlerror returns null or a C string valid until the next dl call.
        let err = unsafe { libc::dlerror() };
        let err = if err.is_null() {
            "unknown error".to_string()
        } else {
            unsafe { std::ffi::CStr::from_ptr(err) }
                .to_string_lossy()
                .into_owned()
        };
        tried.push(format!("{candidate}: {err}"));
    }
    Err(CudaBackendMissing(tried.join("; ")))
}

/// `libtorch_cuda.so` could not be loaded: each place tried, with the loader's reason.
#[derive(Debug, thiserror::Error)]
#[error("libtorch's CUDA backend could not be loaded ({0})")]
pub struct CudaBackendMissing(String);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_is_cpu() {
        assert_eq!(select(ComputeDevice::Cpu), (Device::Cpu, None));
    }
}
