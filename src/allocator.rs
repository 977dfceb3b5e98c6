//! glibc's malloc settings for a process that allocates and frees tensors of megabytes at every
//! layer. By default glibc serves such blocks with fresh `mmap`s (its threshold adapts only up to
//! the largest block freed so far) and returns freed heap tops to the system, so libtorch's
//! activations and gradients fault their pages in and have them cleared anew at every step:
//! about 9 % of a training step's time was the kernel's. Blocks up to 32 MiB (glibc's largest
//! threshold) now come from the heap, and freed memory stays with the process for the next step.
//! Measured in `docs/performance.md` ("The allocator"); peak RSS is unchanged.

/// Applies the settings; call once at start, before libtorch allocates. False where glibc
/// refused them; a no-op (true) off glibc.
pub fn keep_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        const MMAP_THRESHOLD: libc::c_int = 32 << 20;
        // SAFETY: mallopt only changes malloc's tuning parameters; it is called before any
        // other thread exists.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, libc::c_int::MAX) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    true
}
