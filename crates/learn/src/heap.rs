//! How the process's heap treats what libtorch frees.
//!
//! A training step allocates and frees the same few hundred MB of
//! activations and gradients every step. glibc's defaults hand a freed block
//! of 128 KiB or more (or a heap top above 128 KiB) back to the kernel, so
//! every step page-faults its working set in again: 7% of a step's time was
//! in the kernel, most of it faults (perf, the quickstart's training, two
//! threads). [`keep_freed_memory`] keeps what was freed in the process
//! instead. The numbers computed do not change (addresses are not inputs of
//! any kernel; libtorch aligns every buffer itself); the process's resident
//! memory stays at its peak, which the stage's declared memory already is.

/// glibc's largest `M_MMAP_THRESHOLD` on 64 bits (`HEAP_MAX_SIZE / 2`).
const MMAP_THRESHOLD_MAX: i32 = 32 << 20;

/// Blocks up to 32 MiB come from the heap and stay there when freed; the
/// heap's top is trimmed only above 2 GiB and grown 256 MiB at a time.
/// Call it once, early (what was mmapped before stays so). Returns whether glibc took all
/// three settings (it refuses none on 64-bit Linux; elsewhere it is a no-op
/// that returns false).
pub fn keep_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallopt only sets allocator parameters, under the main
        // arena's lock.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD_MAX) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX) == 1
                && libc::mallopt(libc::M_TOP_PAD, 256 << 20) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}
