//! Scans dt_fraction upward on uplift tests (B = 10 d, H/B = 1, v_inf = 1, tau = 1, to 2 d)
//! until the run blows up, and prints the energy ledger closure and F0 of each: the
//! measurement behind `scene::stability_limit`.
//! Run: `cargo run --release -p dem --example stability_scan`.

use dem::{packing, uplift, Control, Scene};

fn main() {
    let cases: Vec<(f64, f64)> = std::env::args()
        .nth(1)
        .map(|a| {
            a.split(',')
                .map(|e| (e.parse().expect("e_r"), 0.3))
                .collect()
        })
        .unwrap_or_else(|| {
            vec![
                (0.15, 0.3),
                (0.2, 0.3),
                (0.3, 0.3),
                (0.4, 0.3),
                (0.5, 0.3),
                (0.6, 0.3),
                (0.7, 0.3),
                (0.9, 0.3),
                (0.5, 0.0),
                (0.5, 0.5),
            ]
        });
    for (e, p) in cases {
        let scene = Scene {
            restitution: e,
            polydispersity: p,
            stop_displacement: 2.0,
            ..Scene::default()
        };
        let pk = packing::prepare(&scene.packing_params(), &Control::none()).unwrap();
        let reference = uplift::run(&scene, &pk, &Control::none()).unwrap();
        println!(
            "e_r {e} p {p}: reference f0 {:.2} closure {:.2e}",
            reference.f0, reference.ledger.closure
        );
        let mut f: f64 = std::env::var("START")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(0.15);
        while f < 1.0 {
            let mut s = scene.clone();
            s.dt_fraction = f;
            match uplift::run(&s, &pk, &Control::none()) {
                Ok(r) => {
                    println!(
                        "  dt_fraction {f:.3} closure {:.2e} max_overlap {:.4} f0 {:+.2}%",
                        r.ledger.closure,
                        r.max_overlap,
                        100.0 * (r.f0 / reference.f0 - 1.0)
                    );
                    if r.ledger.closure > 0.1 {
                        break;
                    }
                }
                Err(err) => {
                    println!("  dt_fraction {f:.3} FAILED {err}");
                    break;
                }
            }
            f += 0.025;
        }
    }
}
