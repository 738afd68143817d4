//! How the process's C allocator treats libtorch's tensors.
//!
//! glibc serves every block above its mmap threshold (128 KiB at first, adapting up to
//! 32 MiB) with a fresh `mmap` and returns it with `munmap` when freed, so each update's
//! activations and gradients are new pages that the kernel must fault in and zero. One
//! hidden-256 update on a 5 250-sample rollout touched ≈ 100 000 such pages (measured
//! with `/usr/bin/time`: 447 k page faults and 0.85 s of system time for the learner
//! bench's Formation cases, 35 k and 0.13 s with the settings below). Serving them from
//! the heap and keeping freed memory there reuses the same pages every minibatch
//! (`learner/tests/alloc.rs`).

/// Blocks up to this size come from the heap, not from their own mapping (glibc's
/// maximum on 64-bit: 4 MiB · sizeof(long); a hidden-256 activation is 5.4 MB).
const MMAP_THRESHOLD: i32 = 32 << 20;
/// Freed heap memory is returned to the system only above this much at the top.
const TRIM_THRESHOLD: i32 = 512 << 20;

/// Applies the settings above to this process (call once, before the first tensor).
/// Returns whether the allocator took both.
pub fn keep_freed_memory() -> bool {
    // SAFETY: mallopt only changes allocator parameters; it returns 0 for a value it
    // rejects.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
            && libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
    }
}
