//! The hot path does not allocate: a counting global allocator proves it for every
//! controller's `step` and for the plant's `step`.

use carpal_control::controllers::{ControllerKind, GainPreset, Gains};
use carpal_control::plant::{Plant, PlantParams};
use carpal_control::sim::SimConfig;
use carpal_control::trajectory::Trajectory;
use carpal_control::{Bounds, Controller};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    // Per thread, so the test harness's own threads do not count.
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

fn count() {
    let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations_during(f: impl FnOnce()) -> usize {
    let before = ALLOCATIONS.with(Cell::get);
    f();
    ALLOCATIONS.with(Cell::get) - before
}

#[test]
fn controller_and_plant_steps_do_not_allocate() {
    let trajectory = Trajectory::Group2;
    let cfg = SimConfig::new(PlantParams::nominal(), trajectory, 2.0, 3, Bounds::PAPER);
    for kind in ControllerKind::ALL {
        for preset in [GainPreset::Default, GainPreset::Paper] {
            let mut c = Gains::preset(kind, preset).build(cfg.loop_setup());
            let mut plant = Plant::new(cfg.plant, 3);
            // Sanity: the counter sees allocations at all.
            assert!(allocations_during(|| drop(std::hint::black_box(vec![1u8; 64]))) >= 1);
            let n = allocations_during(|| {
                for k in 0..2000 {
                    let t = k as f64 * 1e-3;
                    let y = plant.measure();
                    let r = cfg.trajectory.reference(t);
                    let u = c.step(&y, &r);
                    plant.step(&u.dp_bar, &cfg.disturbance.d_l_bar(t));
                }
                c.reset();
            });
            assert_eq!(
                n, 0,
                "{kind:?} {preset:?} allocated {n} times in 2000 periods"
            );
        }
    }
}
