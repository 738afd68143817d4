//! `learn.device = "cuda"`, in a test binary of its own: libtorch looks its CUDA hooks up
//! once per process (`tch::manual_seed` does, for one), so the backend must be loaded
//! before any other test of the process touches libtorch.

use tch::{Device, Kind, Tensor};

/// Without the explicit load libtorch would have no CUDA backend at all; with it, a
/// CUDA allocation reaches the CUDA runtime, which on a machine without a GPU fails
/// for want of a driver or device, not for want of a backend. On a GPU machine the
/// allocation succeeds and `select` gives GPU 0.
#[test]
fn cuda_request_loads_the_backend_and_falls_back_to_cpu_without_a_gpu() {
    learner::device::load_cuda_backend().expect("libtorch_cuda.so loads");
    let (device, why) = learner::device::select(protocol::config::ComputeDevice::Cuda);
    match Tensor::f_zeros([2], (Kind::Float, Device::Cuda(0))) {
        Ok(t) => {
            assert_eq!(t.device(), Device::Cuda(0));
            assert_eq!((device, why), (Device::Cuda(0), None));
        }
        Err(err) => {
            let err = err.to_string();
            // Without the backend: "Could not run ... from the 'CUDA' backend" or
            // "Cannot initialize CUDA without ATen_cuda library"; with it here:
            // "Found no NVIDIA driver on your system".
            assert!(
                !err.contains("'CUDA' backend") && !err.contains("ATen_cuda"),
                "no CUDA backend registered: {err}"
            );
            assert_eq!(device, Device::Cpu);
            assert!(why.expect("a reason").contains("no CUDA device"));
        }
    }
}
