//! A counting allocator: the system allocator plus current and peak byte counts, so that
//! `kdray bench-build` can report how much memory a build needed at its worst.
//!
//! The library only defines the type; the `kdray` binary installs it as its
//! `#[global_allocator]` and hands a reference to the measuring code. Code running without
//! it (library users, most tests) simply gets no peak figure.
//!
//! ```
//! use kdray::tools::memory::CountingAllocator;
//! static COUNTER: CountingAllocator = CountingAllocator::new();
//! // Installed with `#[global_allocator] static A: CountingAllocator = CountingAllocator::new();`
//! let (value, peak) = COUNTER.measure(|| 42);
//! assert_eq!((value, peak), (42, 0)); // not installed here, so nothing was counted
//! ```

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

/// [`System`] with atomic counters of the bytes currently allocated and the most ever
/// allocated at once since the last [`CountingAllocator::reset_peak`].
///
/// Counting costs two atomic operations per allocation, which is noise next to a build's
/// own work. `Relaxed` ordering is enough: the counters are statistics, not synchronization.
#[derive(Debug)]
pub struct CountingAllocator {
    current: AtomicUsize,
    peak: AtomicUsize,
}

impl CountingAllocator {
    /// A counter at zero.
    pub const fn new() -> CountingAllocator {
        CountingAllocator { current: AtomicUsize::new(0), peak: AtomicUsize::new(0) }
    }

    /// Bytes allocated right now.
    pub fn current(&self) -> usize {
        self.current.load(Ordering::Relaxed)
    }

    /// Most bytes allocated at once since the last reset.
    pub fn peak(&self) -> usize {
        self.peak.load(Ordering::Relaxed)
    }

    /// Starts a new peak measurement from what is allocated now.
    pub fn reset_peak(&self) {
        self.peak.store(self.current(), Ordering::Relaxed);
    }

    /// Runs `f` and returns its result with the peak bytes it added on top of what was
    /// allocated when it started (peak minus baseline).
    ///
    /// Allocations by other threads during `f` count too; rayon workers started by `f` are
    /// exactly what should count, so run nothing else meanwhile.
    pub fn measure<T>(&self, f: impl FnOnce() -> T) -> (T, usize) {
        self.reset_peak();
        let baseline = self.current();
        let value = f();
        (value, self.peak().saturating_sub(baseline))
    }

    /// Books `bytes` more as allocated and raises the peak if needed.
    fn record_alloc(&self, bytes: usize) {
        let now = self.current.fetch_add(bytes, Ordering::Relaxed) + bytes;
        self.peak.fetch_max(now, Ordering::Relaxed);
    }

    /// Books `bytes` as freed.
    fn record_free(&self, bytes: usize) {
        self.current.fetch_sub(bytes, Ordering::Relaxed);
    }
}

impl Default for CountingAllocator {
    fn default() -> Self {
        CountingAllocator::new()
    }
}

// SAFETY: every call forwards to `System` with the caller's arguments unchanged; the counters
// are only updated after a successful allocation, so they never affect what memory is handed out.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: same contract as our caller's.
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            self.record_alloc(layout.size());
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: same contract as our caller's.
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            self.record_alloc(layout.size());
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as our caller's.
        unsafe { System.dealloc(ptr, layout) };
        self.record_free(layout.size());
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: same contract as our caller's.
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            // Book the growth (or shrink) only; the old block is gone or reused.
            if new_size >= layout.size() {
                self.record_alloc(new_size - layout.size());
            } else {
                self.record_free(layout.size() - new_size);
            }
        }
        p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn peak_follows_the_high_water_mark() {
        let c = CountingAllocator::new();
        c.record_alloc(100);
        c.record_alloc(50);
        c.record_free(120);
        assert_eq!((c.current(), c.peak()), (30, 150));
        c.reset_peak();
        assert_eq!(c.peak(), 30);
        c.record_alloc(10);
        assert_eq!(c.peak(), 40);
    }

    #[test]
    fn measure_reports_peak_above_baseline() {
        let c = CountingAllocator::new();
        c.record_alloc(1000);
        let (v, peak) = c.measure(|| {
            c.record_alloc(300);
            c.record_free(300);
            c.record_alloc(20);
            7
        });
        assert_eq!((v, peak, c.current()), (7, 300, 1020));
    }

    #[test]
    fn global_alloc_calls_are_counted_and_forwarded() {
        let c = CountingAllocator::new();
        let layout = Layout::from_size_align(64, 8).unwrap();
        // SAFETY: the layout has non-zero size; the block is used and freed with matching layouts.
        unsafe {
            let p = c.alloc(layout);
            assert!(!p.is_null());
            p.write_bytes(0xAB, 64);
            let p = c.realloc(p, layout, 256);
            assert!(!p.is_null());
            assert_eq!(*p.add(63), 0xAB, "realloc must keep the contents");
            assert_eq!((c.current(), c.peak()), (256, 256));
            let p = c.realloc(p, Layout::from_size_align(256, 8).unwrap(), 16);
            assert_eq!(c.current(), 16);
            c.dealloc(p, Layout::from_size_align(16, 8).unwrap());
            let z = c.alloc_zeroed(layout);
            assert_eq!(*z.add(10), 0);
            c.dealloc(z, layout);
        }
        assert_eq!((c.current(), c.peak()), (0, 256));
    }
}
