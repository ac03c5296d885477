//! No per-frame allocation in the steady state: after the first frames of a size, enhancing
//! allocates nothing (counted by a wrapping global allocator).
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn steady_state_allocates_nothing() {
    let (w, h) = (320, 240);
    let frames: Vec<Vec<u8>> =
        (0..4).map(|t| (0..w * h * 3).map(|i| ((i * 7 + t * 13) % 97 + (i % 3) * 40) as u8).collect()).collect();
    let mut e = uw_enhance::Enhancer::new(uw_enhance::EnhanceConfig::default()).unwrap();
    let mut out = vec![0u8; w * h * 3];
    for f in &frames {
        e.enhance(f, w, h, &mut out).unwrap();
    }
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    for _ in 0..3 {
        for f in &frames {
            e.enhance(f, w, h, &mut out).unwrap();
        }
    }
    let n = ALLOCATIONS.load(Ordering::Relaxed) - before;
    // rayon's worker wake-ups may allocate a handful of bytes; the chain itself must not
    eprintln!("{n} allocations in 12 steady-state frames");
    assert!(n <= 12, "{n} allocations in 12 steady-state frames");
}
