//! A counting global allocator, for tests and benches only: the proof that a real-time path
//! allocates nothing is a test binary that installs [`CountingAlloc`] as its
//! `#[global_allocator]`, switches counting on around the path and asserts the count.
//!
//! [`CountingAlloc`] forwards every call to [`System`] and, while counting is on, adds one to its
//! counter per `alloc` and `realloc` (and per `dealloc` too, when built with
//! [`CountingAlloc::counting_frees`]). Whether counting is on is either one process-wide switch
//! ([`Scope::Process`]: allocations of every thread count) or a switch per thread
//! ([`Scope::Thread`]: only allocations of the threads that switched it on count). Production
//! binaries never install it.
//!
//! ```
//! use chiron_rt::alloc_count::{CountingAlloc, Scope};
//!
//! #[global_allocator]
//! static ALLOC: CountingAlloc = CountingAlloc::new(Scope::Thread);
//!
//! fn main() {
//!     let samples = vec![1.0_f64, 2.0, 3.0];
//!     ALLOC.start();
//!     let sum: f64 = samples.iter().sum(); // the path under test
//!     ALLOC.stop();
//!     assert_eq!(ALLOC.count(), 0, "summing allocated");
//!     assert_eq!(sum, 6.0);
//! }
//! ```

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

thread_local! {
    /// Whether this thread's allocations count (for [`Scope::Thread`] allocators).
    static THREAD_COUNTING: Cell<bool> = const { Cell::new(false) };
}

/// Which allocations a [`CountingAlloc`] counts while counting is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scope {
    /// Those of every thread of the process: one switch for all.
    Process,
    /// Only those of the threads that called [`CountingAlloc::start`] (a switch per thread).
    Thread,
}

/// A `GlobalAlloc` wrapper around [`System`] that counts allocations while switched on (see
/// the module doc). For test and bench binaries only.
#[derive(Debug)]
pub struct CountingAlloc {
    scope: Scope,
    count_frees: bool,
    process_counting: AtomicBool,
    count: AtomicUsize,
}

impl CountingAlloc {
    /// An allocator counting `alloc` and `realloc` calls within `scope`, switched off.
    pub const fn new(scope: Scope) -> Self {
        Self {
            scope,
            count_frees: false,
            process_counting: AtomicBool::new(false),
            count: AtomicUsize::new(0),
        }
    }

    /// The same, counting `dealloc` calls as well (a path that frees what it did not
    /// allocate in the window is caught too).
    pub const fn counting_frees(mut self) -> Self {
        self.count_frees = true;
        self
    }

    /// Switches counting on (for [`Scope::Thread`]: on the calling thread).
    pub fn start(&self) {
        self.set_counting(true);
    }

    /// Switches counting off (for [`Scope::Thread`]: on the calling thread).
    pub fn stop(&self) {
        self.set_counting(false);
    }

    /// Switches counting on or off (for [`Scope::Thread`]: on the calling thread).
    pub fn set_counting(&self, on: bool) {
        match self.scope {
            Scope::Process => self.process_counting.store(on, Ordering::SeqCst),
            Scope::Thread => THREAD_COUNTING.with(|c| c.set(on)),
        }
    }

    /// The allocations counted since the start or the last [`reset`](Self::reset) or
    /// [`take`](Self::take).
    pub fn count(&self) -> usize {
        self.count.load(Ordering::SeqCst)
    }

    /// Sets the count back to zero.
    pub fn reset(&self) {
        self.count.store(0, Ordering::SeqCst);
    }

    /// The count, set back to zero in the same step.
    pub fn take(&self) -> usize {
        self.count.swap(0, Ordering::SeqCst)
    }

    /// Whether the allocation being made now counts.
    fn counting(&self) -> bool {
        match self.scope {
            Scope::Process => self.process_counting.load(Ordering::Relaxed),
            // a thread being torn down has no switch left: it was not switched on
            Scope::Thread => THREAD_COUNTING.try_with(|c| c.get()).unwrap_or(false),
        }
    }

    fn tally(&self) {
        if self.counting() {
            self.count.fetch_add(1, Ordering::Relaxed);
        }
    }
}

// SAFETY: every call is forwarded unchanged to the system allocator; the wrapper only counts
// (an atomic add and a thread-local read, neither of which allocates).
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        self.tally();
        // SAFETY: the caller's layout, under the caller's contract.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if self.count_frees {
            self.tally();
        }
        // SAFETY: `ptr` came from `System` (every allocation above does), with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        self.tally();
        // SAFETY: as for `dealloc`, under the caller's contract for `new_size`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_switched_off_allocator_counts_nothing_and_a_switched_on_one_counts() {
        let a = CountingAlloc::new(Scope::Thread).counting_frees();
        let layout = Layout::from_size_align(16, 8).unwrap();
        // SAFETY: a matched allocate/free of the same layout through the same allocator.
        unsafe { a.dealloc(a.alloc(layout), layout) };
        assert_eq!(a.count(), 0);
        a.start();
        // SAFETY: as above.
        unsafe { a.dealloc(a.alloc(layout), layout) };
        a.stop();
        assert_eq!(a.take(), 2);
        assert_eq!(a.count(), 0);
    }

    #[test]
    fn without_counting_frees_only_allocations_count() {
        let a = CountingAlloc::new(Scope::Process);
        let layout = Layout::from_size_align(16, 8).unwrap();
        a.start();
        // SAFETY: a matched allocate/grow/free through the same allocator.
        unsafe {
            let p = a.alloc(layout);
            let p = a.realloc(p, layout, 32);
            a.dealloc(p, Layout::from_size_align(32, 8).unwrap());
        }
        a.stop();
        assert_eq!(a.count(), 2);
        a.reset();
        assert_eq!(a.count(), 0);
    }
}
