//! Process-wide allocator tuning, called once by the binaries.

/// Keeps freed heap memory in the process instead of handing it back to the kernel.
///
/// glibc unmaps or trims freed blocks of a few MB, so the next tensor of the same size faults
/// its pages in again, and with two threads every unmap is a TLB shootdown on the other core.
/// The network frees and re-allocates such tensors on every layer: on 2 threads this took the
/// backward pass of one 64→64 sparse conv layer on a real scan from 47 ms to 15 ms
/// (`examples/bench_conv` in solvr-net). The cost is that peak RSS stays reserved.
/// Blocks above 32 MB (glibc's ceiling for the threshold) are still mapped and unmapped.
pub fn retain_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator parameters; it is called before other threads
    // allocate, and a rejected value leaves glibc's defaults in place.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}
