//! Evaluation allocates nothing (a counting global allocator for this test binary).

use super::*;

mod counting {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;

    thread_local! {
        // Per thread, so that tests running in parallel do not interfere.
        static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
    }

    pub(super) struct Counting;

    fn bump() {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
    }

    pub(super) fn allocations() -> usize {
        ALLOCATIONS.with(Cell::get)
    }

    // SAFETY: forwards every call unchanged to the system allocator.
    unsafe impl GlobalAlloc for Counting {
        unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
            bump();
            unsafe { System.alloc(layout) }
        }
        unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
            bump();
            unsafe { System.alloc_zeroed(layout) }
        }
        unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
            bump();
            unsafe { System.realloc(ptr, layout, new_size) }
        }
        unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
            unsafe { System.dealloc(ptr, layout) }
        }
    }

    #[global_allocator]
    static GLOBAL: Counting = Counting;
}

#[test]
fn evaluation_does_not_allocate() {
    let e = p("sqrt(2)*sin(x + pi/4) + x/2 - 1 + x^x/(1 + x^2) + abs(x - 1)^3 + atan(x)*ln(2 + x)");
    // Deep enough for the out-of-line large-stack path.
    let deep = p(&format!(
        "({0})*({0}) + ({0})*({0})",
        "sin(x)*sin(x) + cos(x)*cos(x)"
    ));
    assert!(deep.need > SMALL_STACK, "{}", deep.need);
    let before = counting::allocations();
    let mut acc = 0.0;
    for i in 0..1000 {
        let x = 0.1 + 0.001 * f64::from(i);
        let (v, d1, d2) = e.eval_derivs(x);
        acc += v + d1 + d2 + e.eval(x);
        let (v, d1, d2) = deep.eval_derivs(x);
        acc += v + d1 + d2 + deep.eval(x);
    }
    let after = counting::allocations();
    assert!(acc.is_finite());
    assert_eq!(after - before, 0, "eval/eval_derivs allocated");
    // The counter works: parsing allocates.
    let _ = p("x + 1");
    assert!(counting::allocations() > after);
}
