//! "Allocate nothing in a time-step loop", checked: this binary's global allocator
//! counts the allocations of the current thread (a const-initialized thread-local, so
//! counting itself never allocates and the other tests running on other threads do not
//! disturb the count).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::collections::BTreeMap;

use shared::model::Model;
use shared::model::bit_rock::BitLoad;
use shared::model::newmark::{Newmark, PointLaw};
use shared::model::params::{ModelParams, ParamValue, Preset};
use shared::model::window::Window;
use shared::random::GMatrix;

struct CountingAllocator;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: every method forwards to the system allocator unchanged; the count is a
// thread-local `Cell` with const initialization (no allocation, no re-entrancy).
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

fn model(preset: Preset, overrides: &[(&str, f64)]) -> Model {
    let o: BTreeMap<String, ParamValue> = overrides
        .iter()
        .map(|(k, v)| (k.to_string(), ParamValue::Number(*v)))
        .collect();
    Model::new(preset, ModelParams::for_preset(preset, &o).expect("params")).expect("model")
}

struct Bit<'a>(&'a Model);
impl PointLaw for Bit<'_> {
    fn load(&self, v: [f64; 2]) -> BitLoad {
        self.0.law.load(&GMatrix::IDENTITY, v[0], v[1])
    }
}

/// The counter sees allocations (else the tests below could not fail).
#[test]
fn the_counter_counts() {
    let before = allocations();
    let v = std::hint::black_box(vec![1.0f64; 100]);
    assert!(allocations() > before);
    drop(v);
}

/// 2 000 steps of the seed preset with every explicit force on (impacts, rubbing,
/// f_KE, f_SE, fluid) through the fixed point: zero allocations.
#[test]
fn a_seed_time_step_allocates_nothing() {
    let m = model(Preset::Seed, &[]);
    let law = Bit(&m);
    let forces = m.forces.as_ref().expect("seed preset has explicit forces");
    let mut work = forces.work();
    let mut nm = Newmark::new(&m.system, m.params.dt, 0.25, 0.5, 10);
    let mut s = nm.initial_state_with(
        vec![0.0; m.n_modes()],
        m.initial_velocity.clone(),
        &law,
        &mut work,
    );
    let before = allocations();
    for _ in 0..2_000 {
        nm.step_with(&mut s, &law, &mut work).expect("step");
    }
    assert_eq!(allocations() - before, 0, "allocations in 2000 seed steps");
    assert!(nm.stats().fixed_point_iterations >= 2_000);
}

/// A whole realization allocates a fixed number of times, whatever its length: 1 s
/// and 2 s of the seed preset with the same number of samples allocate alike (the
/// record is sized before the loop). Also the axial–torsional preset.
#[test]
fn a_realizations_allocations_do_not_grow_with_its_steps() {
    for preset in [Preset::Seed, Preset::AxialTorsional] {
        let count = |t_end: f64| {
            let m = model(preset, &[("t_end", t_end)]);
            let w = Window {
                t_start: t_end - 0.5,
                t_end,
                n_t: 50,
            };
            let before = allocations();
            let sim = m.simulate(GMatrix::IDENTITY, &w).expect("simulates");
            let n = allocations() - before;
            assert!(sim.record.omega_bit.iter().all(|v| v.is_finite()));
            (n, sim.stats.n_steps)
        };
        let (short, long) = (count(1.0), count(2.0));
        assert!(long.1 > short.1 + 10_000, "{preset:?}: {short:?} {long:?}");
        assert_eq!(
            short.0, long.0,
            "{preset:?}: allocations grow with the steps"
        );
    }
}
