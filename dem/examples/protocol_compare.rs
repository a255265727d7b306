//! Compares the settling protocols: cost and packing statistics over seeds, and the drag they
//! give. Run: `cargo run --release -p dem --example protocol_compare -- [DEPTH_RATIO] [SEEDS]`.

use dem::packing::{prepare_with, Protocol};
use dem::{uplift, Control, Scene};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let depth_ratio: f64 = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(2.0);
    let seeds: u64 = args.get(2).and_then(|a| a.parse().ok()).unwrap_or(4);
    println!("B = 10 d, H/B = {depth_ratio}: protocol, seed, settle time [t_g], steps, packing fraction, rho, plate grains, plate width, F0(v=3, tau=1)/F_s, F0(v=1)/F_s, cost / 5 uplift tests (v=1, to 2 d)");
    let v2 = Protocol {
        fall_dt_fraction: dem::packing::PREPARATION_DT_FRACTION,
        ..Protocol::default()
    };
    for (name, protocol) in [
        ("straightforward", Protocol::straightforward()),
        ("v2 (dt t_c/20)", v2),
        ("default", Protocol::default()),
    ] {
        for seed in 1..=seeds {
            let scene = Scene {
                depth_ratio,
                seed,
                stop_displacement: 2.0,
                ..Scene::default()
            };
            let p = prepare_with(&scene.packing_params(), &protocol, &Control::none())
                .expect("settles");
            let mut line = format!(
                "{name:>16} {seed} {:6.1} {:7} {:.4} {:.4}",
                p.stats.settle_time,
                p.stats.settle_steps,
                p.stats.packing_fraction,
                p.stats.bulk_density
            );
            for v in [3.0, 1.0] {
                let s = Scene {
                    v_inf: v,
                    ..scene.clone()
                };
                let r = uplift::run(&s, &p, &Control::none()).expect("uplift");
                if v == 3.0 {
                    line += &format!(" {:3} {:6.2}", r.plate.grains, r.plate.width);
                }
                line += &format!(" {:6.3}", r.f0 / r.f_s);
                if v == 1.0 {
                    let budget = 5.0 * r.steps as f64 * r.grains as f64;
                    let cost = p.stats.settle_steps as f64 * p.grains.len() as f64;
                    line += &format!(" {:5.2}", cost / budget);
                }
            }
            println!("{line}");
        }
    }
}
