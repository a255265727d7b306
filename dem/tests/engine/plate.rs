//! The plate rules (`dem::plate::PlateRule`) and the wave pulse (`dem::wave`): each rule makes
//! the plate it describes, and the pulse's front crosses the packing at about one diameter
//! per collision time, the long-wavelength speed of a chain of masses m and springs E d that
//! the model's t_w = (H/d) t_c assumes.

use dem::grains::Kind;
use dem::plate::{self, PlateRule};
use dem::uplift::{self, Options};
use dem::wave::{self, Pulse};
use dem::{Control, Scene};

use crate::fixtures::packing_for;

fn plate_of(scene: &Scene, rule: PlateRule) -> (dem::Packing, plate::Cut) {
    let p = packing_for(scene);
    let c = plate::cut(&p, scene, &rule).expect("plate");
    (p, c)
}

#[test]
fn each_plate_rule_makes_the_plate_it_describes() {
    let scene = Scene::default();
    let (p, band) = plate_of(&scene, PlateRule::default());
    let y_line = p.stats.surface_height - scene.depth_ratio * scene.plate_width;
    // A band twice as thick holds about twice the grains (the packing is homogeneous).
    let (_, thick) = plate_of(
        &scene,
        PlateRule::Band {
            half_thickness: 1.0,
        },
    );
    let ratio = thick.geometry.grains as f64 / band.geometry.grains as f64;
    assert!((1.4..2.6).contains(&ratio), "band 2 d / band 1 d = {ratio}");
    // Every disk of the crossing plate crosses the line, and every free disk that crosses it
    // within the plate's span is in the plate.
    let (_, cross) = plate_of(&scene, PlateRule::Crossing);
    let g = &cross.grains;
    let centre = 0.5 * p.width;
    for k in 0..g.len() {
        let crosses = (g.pos[k].y - y_line).abs() <= g.radius[k]
            && (g.pos[k].x - centre).abs() <= 0.5 * scene.plate_width;
        match g.kind[k] {
            Kind::Plate => assert!(crosses, "plate grain {k} does not cross the line"),
            Kind::Free => assert!(!crosses, "free grain {k} crosses the line"),
            Kind::Floor => {}
        }
    }
    // The row: round(B) touching disks of diameter d, exactly B wide, on the line; no free
    // grain overlaps it before the packing settles around it.
    let (_, row) = plate_of(&scene, PlateRule::Row);
    assert_eq!(row.geometry.grains, 10);
    assert!(
        (row.geometry.width - 10.0).abs() < 1e-9,
        "{}",
        row.geometry.width
    );
    assert!((row.geometry.height - y_line).abs() < 1e-9);
    let plate: Vec<usize> = (0..row.grains.len())
        .filter(|&k| row.grains.kind[k] == Kind::Plate)
        .collect();
    for k in 0..row.grains.n_free {
        for &j in &plate {
            let d = (row.grains.pos[k] - row.grains.pos[j]).length();
            assert!(
                d >= row.grains.radius[k] + 0.5,
                "grain {k} overlaps the row"
            );
        }
    }
}

#[test]
fn a_row_plate_settles_once_and_pulls_like_a_plate() {
    // Settled around the row, the packing is at rest (kinetic energy per grain below the
    // preparation's threshold after the relaxation) and the plate is where it was put, H
    // below the new surface within a grain; pulled at v_inf = 1, it meets more than F_s.
    let scene = Scene {
        stop_after_peak: Some(1.0),
        sample_interval: Some(0.0),
        ..Scene::default()
    };
    let p = packing_for(&scene);
    let settled = plate::with_row_plate(&p, &scene, &Control::none()).expect("settles");
    assert!(
        settled.stats.ke_per_grain < 1e-5,
        "{}",
        settled.stats.ke_per_grain
    );
    let options = Options {
        plate: PlateRule::Row,
    };
    let r = uplift::run_with(&scene, &settled, &options, &Control::none()).expect("runs");
    assert_eq!(r.plate.grains, 10);
    assert!(
        (r.plate.depth - 10.0).abs() < 1.0,
        "depth {}",
        r.plate.depth
    );
    assert!(r.f0 > r.f_s, "F0 = {} <= F_s = {}", r.f0, r.f_s);
    // The same as building and settling the row inside the test (up to the restart of the
    // integrator from the saved state): the two F0 agree to a few per cent.
    let direct = uplift::run_with(&scene, &p, &options, &Control::none()).expect("runs");
    assert!(
        (direct.f0 / r.f0 - 1.0).abs() < 0.1,
        "F0 {} (settled in the test) against {} (settled once)",
        direct.f0,
        r.f0
    );
}

#[test]
fn the_pulse_front_crosses_the_packing_at_about_one_diameter_per_collision_time() {
    // Measured over 4 seeds at H/B = 1-4 (docs/validation/depth.md): the front (20 % of a
    // layer's largest response) at 0.9-1.06 d/t_c, the peak at 0.6-0.8 d/t_c.
    let scene = Scene {
        depth_ratio: 2.0,
        ..Scene::default()
    };
    let p = packing_for(&scene);
    let w = wave::measure(
        &scene,
        &p,
        &Options::default(),
        &Pulse::default(),
        &Control::none(),
    )
    .expect("pulse");
    assert!(w.arrivals.len() >= 8, "{} layers", w.arrivals.len());
    assert!(
        (0.8..1.2).contains(&w.front_speed),
        "front {}",
        w.front_speed
    );
    assert!((0.5..0.9).contains(&w.peak_speed), "peak {}", w.peak_speed);
    // The response decays upwards (spreading and damping) and arrives in order.
    let first = &w.arrivals[1];
    let last = w.arrivals.last().expect("layers");
    assert!(last.peak < first.peak, "{} >= {}", last.peak, first.peak);
    assert!(last.t_front > first.t_front);
}
