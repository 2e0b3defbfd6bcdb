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
use std::sync::atomic::{AtomicBool, AtomicIsize, Ordering};

/// [`System`] with atomic counters of the heap bytes allocated while a
/// [`CountingAllocator::measure`] runs, and the most allocated at once.
///
/// Outside a measurement an allocation costs one relaxed load more than [`System`]'s. Counting
/// itself is not free: with two threads allocating, the shared counters' cache line bounces
/// between the cores (measured 15-25% on the dragon's build), which is why only measurements
/// count. `Relaxed` ordering is enough: the counters are statistics, not synchronization.
#[derive(Debug)]
pub struct CountingAllocator {
    counting: AtomicBool,
    current: AtomicIsize,
    peak: AtomicIsize,
}

impl CountingAllocator {
    /// A counter that is not counting.
    pub const fn new() -> CountingAllocator {
        CountingAllocator { counting: AtomicBool::new(false), current: AtomicIsize::new(0), peak: AtomicIsize::new(0) }
    }

    /// Bytes allocated minus bytes freed since the current (or last) measurement started;
    /// negative when it freed more than it allocated.
    pub fn current(&self) -> isize {
        self.current.load(Ordering::Relaxed)
    }

    /// Most of [`CountingAllocator::current`] at any moment of the current (or last) measurement.
    pub fn peak(&self) -> usize {
        self.peak.load(Ordering::Relaxed).max(0) as usize
    }

    /// Runs `f`, counting, and returns its result with the most bytes it had allocated on top
    /// of what was allocated when it started.
    ///
    /// Allocations by other threads during `f` count too; rayon workers started by `f` are
    /// exactly what should count, so run nothing else meanwhile (and no other measurement).
    pub fn measure<T>(&self, f: impl FnOnce() -> T) -> (T, usize) {
        self.current.store(0, Ordering::Relaxed);
        self.peak.store(0, Ordering::Relaxed);
        self.counting.store(true, Ordering::Relaxed);
        let value = f();
        self.counting.store(false, Ordering::Relaxed);
        (value, self.peak())
    }

    /// Books `bytes` more as allocated and raises the peak if needed, while measuring.
    #[inline]
    fn record_alloc(&self, bytes: usize) {
        if self.counting.load(Ordering::Relaxed) {
            let now = self.current.fetch_add(bytes as isize, Ordering::Relaxed) + bytes as isize;
            self.peak.fetch_max(now, Ordering::Relaxed);
        }
    }

    /// Books `bytes` as freed, while measuring.
    #[inline]
    fn record_free(&self, bytes: usize) {
        if self.counting.load(Ordering::Relaxed) {
            self.current.fetch_sub(bytes as isize, Ordering::Relaxed);
        }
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
    fn only_measurements_count() {
        let c = CountingAllocator::new();
        c.record_alloc(1000);
        assert_eq!((c.current(), c.peak()), (0, 0), "not measuring");
        let (v, peak) = c.measure(|| {
            c.record_alloc(100);
            c.record_alloc(50);
            c.record_free(120);
            assert_eq!(c.current(), 30);
            c.record_alloc(20);
            7
        });
        assert_eq!((v, peak, c.current()), (7, 150, 50));
        c.record_alloc(5000);
        assert_eq!(c.peak(), 150, "counting stopped with the measurement");
    }

    #[test]
    fn freeing_older_memory_counts_against_the_measurement() {
        let c = CountingAllocator::new();
        let ((), peak) = c.measure(|| {
            c.record_free(300);
            c.record_alloc(200);
        });
        assert_eq!((peak, c.current()), (0, -100));
    }

    #[test]
    fn global_alloc_calls_are_counted_and_forwarded() {
        let c = CountingAllocator::new();
        let layout = Layout::from_size_align(64, 8).unwrap();
        // SAFETY: the layout has non-zero size; the block is used and freed with matching layouts.
        let ((), peak) = c.measure(|| unsafe {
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
        });
        assert_eq!((c.current(), peak), (0, 256));
    }
}
