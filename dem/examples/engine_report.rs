//! Prints the engine's headline figures: restitution of binary collisions, energy drift of an
//! elastic gas, the quasi-static capacity, and F0(v_inf) for B = 10 d, H/B = 3, tau = 1 against
//! the paper's alpha = 390. Run: `cargo run --release -p dem --example engine_report`.

use dem::analysis;
use dem::contact::ContactLaw;
use dem::grains::Grains;
use dem::neighbours::Domain;
use dem::system::{PlateState, System};
use dem::{packing, uplift, Control, Scene};
use glam::DVec2;
use rand::{Rng, SeedableRng};

const STILL: PlateState = PlateState {
    displacement: 0.0,
    velocity: 0.0,
};

fn restitution(e: f64, gap: f64) -> f64 {
    let law = ContactLaw::new(1e4, e, 0.5);
    let p1 = DVec2::new(500.0, 500.0);
    let p2 = p1 + DVec2::new(1.0 + gap, 0.0);
    let mut g = Grains::new(&[(p1, 0.5), (p2, 0.5)], &[]);
    g.vel[0] = DVec2::X;
    g.vel[1] = -DVec2::X;
    let domain = Domain {
        width: 1e6,
        height: None,
    };
    let mut sys = System::new(g, domain, law, 0.01 / 20.0, 0.0);
    let mut started = false;
    for _ in 0..100_000 {
        sys.advance(STILL).expect("stable");
        if sys.sums.loaded > 0 {
            started = true;
        } else if started {
            break;
        }
    }
    (sys.grains.vel[1].x - sys.grains.vel[0].x) / 2.0
}

fn energy_drift() -> f64 {
    let law = ContactLaw::new(1e4, 1.0, 0.0);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut free = Vec::new();
    for i in 0..20 {
        for j in 0..20 {
            let p = DVec2::new(0.75 + 1.5 * i as f64, 0.75 + 1.5 * j as f64);
            free.push((p, 0.35 + 0.15 * rng.gen::<f64>()));
        }
    }
    let mut g = Grains::new(&free, &[]);
    for v in g.vel.iter_mut() {
        *v = DVec2::new(rng.gen::<f64>() - 0.5, rng.gen::<f64>() - 0.5) * 2.0;
    }
    let domain = Domain {
        width: 30.0,
        height: Some(30.0),
    };
    let mut sys = System::new(g, domain, law, 0.01 / 20.0, 0.0);
    let e0 = sys.total_energy();
    for _ in 0..10_000 {
        sys.advance(STILL).expect("stable");
    }
    (sys.total_energy() - e0).abs() / e0
}

fn main() {
    println!("restitution at dt = t_c/20, equal disks, 10 phases of first touch:");
    for e in [0.3, 0.5, 0.7, 0.95] {
        let r: Vec<f64> = (0..10)
            .map(|k| restitution(e, 0.01 + 1e-4 * k as f64))
            .collect();
        let (m, sd) = analysis::mean_std(&r);
        println!(
            "  e_r = {e:<4}  measured {m:.5} +- {sd:.5}  (error of the mean {:+.2} %)",
            100.0 * (m - e) / e
        );
    }
    println!(
        "elastic gas, 400 disks, 1e4 steps: relative energy drift {:.2e}",
        energy_drift()
    );

    let qs: Scene =
        serde_json::from_str(r#"{"v_inf": 0.1, "stop_displacement": 2.0}"#).expect("scene");
    let p = packing::prepare(&qs.packing_params(), &Control::none()).expect("packing");
    let r = uplift::run(&qs, &p, &Control::none()).expect("uplift");
    println!(
        "quasi-static B=10 H/B=1 v=0.1: F0 = {:.1}, F_s = {:.1}, F0/F_s = {:.3}, ledger closure {:.1e}",
        r.f0, r.f_s, r.f0 / r.f_s, r.ledger.closure
    );

    println!("B=10 H/B=3 tau=1, seeds 1-3 (paper: F0 = F_s + 390 v_inf):");
    let mut alphas = Vec::new();
    for seed in 1..=3 {
        let base = Scene {
            depth_ratio: 3.0,
            stop_displacement: 3.0,
            seed,
            ..Scene::default()
        };
        let p = packing::prepare(&base.packing_params(), &Control::none()).expect("packing");
        let (mut vs, mut fs) = (Vec::new(), Vec::new());
        let mut f_s = 0.0;
        let mut m_h = 0.0;
        let mut t_w = 0.0;
        for v in [0.5, 1.0, 2.0, 3.0] {
            let s = Scene {
                v_inf: v,
                ..base.clone()
            };
            let r = uplift::run(&s, &p, &Control::none()).expect("uplift");
            (f_s, m_h, t_w) = (r.f_s, r.m_h, r.t_w);
            println!(
                "  seed {seed} v_inf = {v}: F0 = {:.1} (paper {:.1}), t_peak = {:.3}, plate {} grains {:.2} d wide, {} steps x {} grains in {:.2} s",
                r.f0,
                r.f_s + 390.0 * v,
                r.t_peak,
                r.plate.grains,
                r.plate.width,
                r.steps,
                r.grains,
                r.wall_s
            );
            vs.push(v);
            fs.push(r.f0);
        }
        let fit = analysis::fit_slope_fixed_intercept(&vs, &fs, f_s).expect("fit");
        let model = analysis::model_alpha(m_h, t_w, 1.0, 2.0);
        println!(
            "  seed {seed}: F_s = {f_s:.1}; alpha (F_s fixed) = {:.0} +- {:.0} m sqrt(g/d); model (beta = 2) {:.0}",
            fit.slope, fit.slope_error, model
        );
        alphas.push(fit.slope);
    }
    let (m, sd) = analysis::mean_std(&alphas);
    println!("  alpha over seeds = {m:.0} +- {sd:.0} m sqrt(g/d) (paper 390)");
}
