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

/// Memory (bytes) the kernel says a new allocation can get without swapping (`MemAvailable`
/// of `/proc/meminfo`); `None` where that is not known.
pub fn available_memory_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    parse_mem_available(&text)
}

fn parse_mem_available(meminfo: &str) -> Option<u64> {
    let line = meminfo.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kb.checked_mul(1024)
}

#[cfg(test)]
mod tests {
    #[test]
    fn reads_mem_available() {
        let text = "MemTotal:       24576000 kB\nMemFree:  100 kB\nMemAvailable:   20000000 kB\n";
        assert_eq!(super::parse_mem_available(text), Some(20_000_000 * 1024));
        assert_eq!(super::parse_mem_available("MemTotal: 5 kB\n"), None);
        #[cfg(target_os = "linux")]
        assert!(super::available_memory_bytes().is_some_and(|b| b > 0));
    }
}
