//! The process allocator: the system allocator, wrapped to count live heap bytes and allocation
//! calls, so the soak can tell memory the process still holds (live bytes growing) from memory
//! the allocator keeps after it was freed (RSS growing while live bytes stay flat).
//!
//! [`limit_arenas`] caps glibc's malloc arenas at two. With glibc's default (eight per core),
//! the pipeline's RSS climbed in looping replays (+40 % over four minutes) while its live heap
//! stayed flat: volumes, feature maps and images of a few MB are allocated and freed on many
//! threads, and every arena kept its own fragmented free space. With two arenas the same run
//! levels off after the warm-up, its speed within the run-to-run spread (about 5 %). jemalloc
//! and mimalloc also levelled off but ran the 3D networks 15-25 % slower here, and a fixed 1 MB
//! mmap threshold (every big buffer straight from the kernel) 30 % slower (docs/OPERATIONS.md).
//!
//! The counters cost two relaxed atomic adds per allocation and one per free.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

/// Caps glibc's malloc arenas at two, unless `MALLOC_ARENA_MAX` is set (glibc reads it itself).
/// Call before any thread starts; elsewhere than glibc it does nothing.
pub fn limit_arenas() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    if std::env::var_os("MALLOC_ARENA_MAX").is_none() {
        // SAFETY: mallopt only changes allocator parameters; no other thread exists yet.
        let ok = unsafe { libc::mallopt(libc::M_ARENA_MAX, 2) };
        if ok != 1 {
            eprintln!("warning: could not limit the malloc arenas (mallopt returned {ok})");
        }
    }
}

/// The system allocator with counters.
pub struct Counting;

static LIVE: AtomicU64 = AtomicU64::new(0);
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

// SAFETY: every method forwards to `System` with the caller's arguments unchanged; the
// counters are side effects that never touch the memory.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: forwarded as received.
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            LIVE.fetch_add(layout.size() as u64, Ordering::Relaxed);
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: forwarded as received.
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            LIVE.fetch_add(layout.size() as u64, Ordering::Relaxed);
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded as received.
        unsafe { System.dealloc(ptr, layout) };
        LIVE.fetch_sub(layout.size() as u64, Ordering::Relaxed);
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: forwarded as received.
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            LIVE.fetch_add(new_size as u64, Ordering::Relaxed);
            LIVE.fetch_sub(layout.size() as u64, Ordering::Relaxed);
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        p
    }
}

/// Bytes allocated and not yet freed.
pub fn live_bytes() -> u64 {
    LIVE.load(Ordering::Relaxed)
}

/// Allocation calls so far (allocations and reallocations).
pub fn allocations() -> u64 {
    ALLOCATIONS.load(Ordering::Relaxed)
}
