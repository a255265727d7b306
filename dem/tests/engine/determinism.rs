//! The same scene and seed give bit-identical packings and results on 1 or 2 threads, and
//! across runs.

use dem::{packing, uplift, Control, Scene};

use crate::fixtures::scene;

fn small() -> Scene {
    scene(serde_json::json!({
        "plate_width": 8, "depth_ratio": 1,
        "v_inf": 2.0, "tau": 0.3, "stop_displacement": 1.0, "seed": 3
    }))
}

fn run_on(threads: usize) -> (Vec<u8>, String) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("pool");
    pool.install(|| {
        let s = small();
        let p = packing::prepare(&s.packing_params(), &Control::none()).expect("packing");
        let mut r = uplift::run(&s, &p, &Control::none()).expect("uplift");
        r.wall_s = 0.0;
        (p.to_bytes(), serde_json::to_string(&r).expect("json"))
    })
}

#[test]
fn results_are_bit_identical_across_thread_counts_and_runs() {
    // Use the pool even for this small system (by default it stays serial below 4,096 grains);
    // other tests running meanwhile are unaffected, since results never depend on it.
    dem::par::set_min_parallel_items(0);
    let (p1, r1) = run_on(1);
    let (p2, r2) = run_on(2);
    let (p1b, r1b) = run_on(1);
    assert!(p1 == p2, "packing bytes differ between 1 and 2 threads");
    assert!(r1 == r2, "uplift result differs between 1 and 2 threads");
    assert!(p1 == p1b && r1 == r1b, "two runs on 1 thread differ");
}
