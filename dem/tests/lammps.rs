//! LAMMPS runs our contact law on our packings (bench/lammps/in.uplift-same): the two checks
//! that make a paired comparison meaningful.
//!
//! - A binary collision in LAMMPS under contact-same.in (the pair definition of
//!   in.uplift-same) rebounds with our e_r: within 0.5 % of our engine's at the scene's time
//!   step, and within 0.5 % of the nominal e_r at a time step that resolves the contact, for
//!   the smallest (D = 0.7 d) and the largest (1.3 d) pair of the default size range.
//! - A packing carried over by `dem lammps-data` has, in LAMMPS' setup, our contact force on
//!   every free and plate grain within 1e-6 of the larger of its magnitude and m g, and our
//!   masses m (D/d)^2.
//!
//! Needs `lmp` (Debian's `lammps`, installed by `.ci/run` when absent).

use std::path::{Path, PathBuf};
use std::process::Command;

use dem::contact::ContactLaw;
use dem::grains::Grains;
use dem::neighbours::Domain;
use dem::system::{PlateState, System};
use dem::Scene;
use glam::DVec2;

fn decks() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench/lammps")
}

fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("dem-lammps-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("scratch folder");
    dir
}

/// Runs `lmp -in DECK -var K V ...` in `dir`; its standard output.
fn lmp(dir: &Path, deck: &str, vars: &[(&str, String)]) -> String {
    let mut cmd = Command::new("lmp");
    cmd.current_dir(dir)
        .args(["-screen", "none", "-echo", "none"])
        .arg("-in")
        .arg(decks().join(deck))
        .arg("-var")
        .arg("DECKDIR")
        .arg(decks());
    for (k, v) in vars {
        cmd.args(["-var", k, v]);
    }
    // -screen none silences the screen; the answers go to a log file read back here.
    cmd.args(["-log", "lmp.log"]);
    let out = cmd.output().expect("lmp runs (apt-get install lammps)");
    let log = std::fs::read_to_string(dir.join("lmp.log")).unwrap_or_default();
    assert!(
        out.status.success(),
        "lmp {deck} failed: {}\n{log}",
        String::from_utf8_lossy(&out.stderr)
    );
    log
}

/// The number after `key = ` in the line starting with `tag`.
fn value(log: &str, tag: &str, key: &str) -> f64 {
    let line = log
        .lines()
        .find(|l| l.starts_with(tag))
        .unwrap_or_else(|| panic!("no {tag} line in\n{log}"));
    let rest = line
        .split(&format!("{key} = "))
        .nth(1)
        .unwrap_or_else(|| panic!("no {key} in {line}"));
    rest.split_whitespace()
        .next()
        .and_then(|x| x.parse().ok())
        .unwrap_or_else(|| panic!("{key} in {line}"))
}

/// Our engine's restitution of a head-on collision of disks of diameters d1, d2 at relative
/// speed 1, at time step `dt`, without gravity.
fn our_restitution(law: ContactLaw, d1: f64, d2: f64, dt: f64) -> f64 {
    let (r1, r2) = (0.5 * d1, 0.5 * d2);
    let p1 = DVec2::new(100.0, 100.0);
    let p2 = p1 + DVec2::new(r1 + r2 + 0.02, 0.0);
    let mut g = Grains::new(&[(p1, r1), (p2, r2)], &[]);
    g.vel[0] = DVec2::new(0.5, 0.0);
    g.vel[1] = DVec2::new(-0.5, 0.0);
    let domain = Domain {
        width: 1e4,
        height: None,
    };
    let mut sys = System::new(g, domain, law, dt, 0.0);
    sys.health.floor = f64::NEG_INFINITY;
    let still = PlateState {
        displacement: 0.0,
        velocity: 0.0,
    };
    for _ in 0..(0.2 / dt).ceil() as u64 {
        sys.advance(still).expect("a stable collision");
    }
    (sys.grains.vel[1].x - sys.grains.vel[0].x) / 1.0
}

/// The 1D clipped spring-dashpot collision of two disks of diameter `d` (mass d^2) at
/// relative speed 1 from a gap of 0.02 d, by velocity Verlet, its dashpot seeing either the
/// predicted velocity v_{n+1/2} + (dt/2) a_n (our engine) or the half-step velocity v_{n+1/2}
/// (LAMMPS' `fix nve/sphere`): the restitution.
fn model_restitution(law: ContactLaw, d: f64, dt: f64, predicted: bool) -> f64 {
    let m = d * d;
    let gamma = law.gamma_n(0.5 * m);
    let (mut x1, mut x2, mut v1, mut v2) = (0.0, d + 0.02, 0.5, -0.5);
    let (mut a1, mut a2) = (0.0, 0.0);
    for _ in 0..(0.2 / dt).ceil() as u64 {
        let (h1, h2) = (v1 + 0.5 * dt * a1, v2 + 0.5 * dt * a2);
        x1 += dt * h1;
        x2 += dt * h2;
        let (u1, u2) = if predicted {
            (h1 + 0.5 * dt * a1, h2 + 0.5 * dt * a2)
        } else {
            (h1, h2)
        };
        let overlap = d - (x2 - x1);
        let f = if overlap > 0.0 {
            dem::contact::normal_force(law.k_n, gamma, overlap, u1 - u2)
        } else {
            0.0
        };
        (a1, a2) = (-f / m, f / m);
        (v1, v2) = (h1 + 0.5 * dt * a1, h2 + 0.5 * dt * a2);
    }
    v2 - v1
}

#[test]
fn a_binary_collision_in_lammps_rebounds_with_our_restitution() {
    let dir = scratch("collision");
    let scene = Scene::default();
    let law = scene.packing_params().contact_law();
    let p = scene.polydispersity;
    for dt_fraction in [scene.dt_fraction, 0.005] {
        let s = Scene {
            dt_fraction,
            ..scene.clone()
        };
        let include = dem::lammps::law_include(&s, 0.0).expect("exportable");
        std::fs::write(dir.join("law.in"), include).expect("law file");
        for d in [1.0 - p, 1.0 + p] {
            let log = lmp(
                &dir,
                "in.collision-same",
                &[
                    ("LAW", "law.in".into()),
                    ("D1", d.to_string()),
                    ("D2", d.to_string()),
                ],
            );
            let theirs = value(&log, "COLLISION:", "e");
            let steps = value(&log, "COLLISION:", "contact_steps");
            let dt = dt_fraction * s.collision_time();
            let ours = our_restitution(law, d, d, dt);
            println!(
                "D = {d}: dt {dt:.1e} ({steps} steps in contact): LAMMPS e = {theirs:.5}, ours {ours:.5}, nominal {}",
                s.restitution
            );
            assert!(
                (theirs / ours - 1.0).abs() < 5e-3,
                "D = {d}, dt = {dt}: LAMMPS {theirs} against ours {ours}"
            );
            // What is left is the velocity the dashpot sees (docs/lammps-paired.md): the
            // codes differ by what the two integrator models differ by, within 30 %.
            let model = model_restitution(law, d, dt, true) - model_restitution(law, d, dt, false);
            println!(
                "  ours - LAMMPS {:+.5}, model predicted - half-step {model:+.5}",
                ours - theirs
            );
            if dt_fraction == scene.dt_fraction {
                assert!(
                    ((ours - theirs) - model).abs() <= 0.3 * model.abs(),
                    "D = {d}: ours - LAMMPS {} against the model's {model}",
                    ours - theirs
                );
            }
            if dt_fraction < scene.dt_fraction {
                assert!(
                    (theirs / s.restitution - 1.0).abs() < 5e-3,
                    "D = {d}, resolved: LAMMPS {theirs} against e_r {}",
                    s.restitution
                );
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_packing_carried_over_has_our_contact_forces_and_masses_at_t_0() {
    let dir = scratch("forces");
    // A small scene with a plate, at a restitution and friction off the defaults.
    let scene = Scene {
        plate_width: 4.0,
        depth_ratio: 1.5,
        width_ratio: 4.0,
        restitution: 0.3,
        friction: 0.4,
        seed: 7,
        stop_displacement: 2.0,
        ..Scene::default()
    };
    let packing =
        dem::packing::prepare(&scene.packing_params(), &dem::Control::none()).expect("packing");
    let export = dem::lammps::export(&scene, &packing).expect("export");
    std::fs::write(dir.join("p.data"), &export.data).expect("data");
    std::fs::write(dir.join("p.data.in"), &export.include).expect("include");
    lmp(
        &dir,
        "in.uplift-same",
        &[
            ("DATA", "p.data".into()),
            ("CHECK", "1".into()),
            ("FOUT", "setup.dump".into()),
        ],
    );
    let dump = std::fs::read_to_string(dir.join("setup.dump")).expect("the setup dump");
    let atoms = dump
        .split("ITEM: ATOMS id type mass fx fy\n")
        .nth(1)
        .expect("the dump's atoms");
    let cut =
        dem::plate::cut(&export.packing, &scene, &dem::plate::PlateRule::default()).expect("plate");
    let (mut checked, mut worst) = (0, 0.0_f64);
    for line in atoms.lines().filter(|l| !l.trim().is_empty()) {
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|x| x.parse().expect("a number"))
            .collect();
        let (k, kind) = (v[0] as usize - 1, v[1] as u8);
        if kind == 2 {
            continue; // the floor is frozen: LAMMPS zeroes its force
        }
        if kind == 1 {
            let m = cut.grains.mass[k];
            assert!(
                (v[2] / m - 1.0).abs() < 1e-12,
                "mass of {k}: {} against {m}",
                v[2]
            );
        }
        let ours = export.forces[k];
        let theirs = DVec2::new(v[3], v[4]);
        let err = (theirs - ours).length() / ours.length().max(1.0);
        worst = worst.max(err);
        checked += 1;
    }
    assert_eq!(checked, cut.grains.len() - floor_count(&cut.grains));
    println!("{checked} grains: largest force difference {worst:.2e} (of max(|f|, m g))");
    assert!(
        worst < 1e-6,
        "largest relative force difference {worst:.3e}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

fn floor_count(g: &Grains) -> usize {
    g.kind
        .iter()
        .filter(|k| **k == dem::grains::Kind::Floor)
        .count()
}
