//! A pendulum step allocates nothing (the environment hands out borrowed buffers): counted with
//! a global allocator that tallies every allocation in this test binary.

use ara3c::env::params::EnvParams;
use ara3c::env::pendulum::{Pendulum, PendulumConfig, Version};
use ara3c::env::perturb::Perturbations;
use ara3c::env::Env;
use ara3c::world;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// Allocations made by this thread: the count is per thread, so that the test harness's own
    /// threads (which may allocate at any moment) do not count against the stepping loop.
    static THREAD_ALLOCATIONS: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // `try_with`: during thread teardown the slot may be gone; such allocations are not ours.
        let _ = THREAD_ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

fn thread_allocations() -> usize {
    THREAD_ALLOCATIONS.with(|c| c.get())
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations made by 10 000 steps of `env` (reset first).
fn allocations_in_steps(env: &mut dyn Env) -> usize {
    env.reset(Some(1)).unwrap();
    let before = thread_allocations();
    let mut total = 0.0;
    for t in 0..10_000 {
        let a = ((t as f64) * 0.1).sin() * 2.5;
        let s = env.step(&[a], &[-a]).unwrap();
        total += s.reward + s.applied_protagonist[0] + s.obs[2];
    }
    let after = thread_allocations();
    assert!(total.is_finite());
    after - before
}

#[test]
fn stepping_allocates_nothing() {
    // The counter counts: one allocation is seen.
    let (before, before_here) = (ALLOCATIONS.load(Ordering::Relaxed), thread_allocations());
    let v = std::hint::black_box(vec![1u8; 10]);
    assert!(ALLOCATIONS.load(Ordering::Relaxed) > before && v.len() == 10);
    assert!(thread_allocations() > before_here);

    for version in [Version::V0, Version::V1] {
        let cfg = PendulumConfig {
            time_limit: 100_000,
            ..Default::default()
        };
        let mut env = Pendulum::new(version, cfg, "pendulum").unwrap();
        env.set_difficulty(0.3).unwrap();
        let n = allocations_in_steps(&mut env);
        assert_eq!(n, 0, "{version:?}: {n} allocations in 10 000 steps");
    }
    wrapped_steps_allocate_nothing();
}

/// Every perturbation wrapper at once (called from the one test, so that no other test's
/// allocations run concurrently with the count).
fn wrapped_steps_allocate_nothing() {
    let mut params = EnvParams::new();
    params.set("time_limit", 100_000);
    let every = Perturbations {
        obs_noise: 0.1,
        actuator_noise: 0.1,
        actuator_gain: 0.8,
        impact: Some("3@100:50".parse().unwrap()),
        obs_delay: 3,
        action_delay: 2,
    };
    for name in ["pendulum-v0", "pendulum-v1"] {
        let mut env = world::make(name, &params, &every, 0.3).unwrap();
        let n = allocations_in_steps(env.as_mut());
        assert_eq!(n, 0, "{name}: {n} allocations in 10 000 wrapped steps");
    }
}
