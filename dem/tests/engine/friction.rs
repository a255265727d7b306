//! A disk sliding on the floor: it decelerates at mu g while it slides and rolls at 2/3 of its
//! initial speed once the contact point stops slipping (solid disk, I = M R^2 / 2).

use dem::contact::ContactLaw;
use dem::grains::{Grains, Kind};
use dem::neighbours::Domain;
use dem::system::{PlateState, System};
use glam::DVec2;

#[test]
fn sliding_disk_decelerates_at_mu_g_and_rolls_at_two_thirds_speed() {
    let (mu, v0, r) = (0.5, 1.0, 0.5);
    let law = ContactLaw::new(1e4, 0.5, mu);
    // The floor: a fixed disk so large (R = 1e4 d) that it is flat over the distance slid.
    let wall = 1e4;
    let centre = DVec2::new(500.0, 500.0);
    // Rest at the static overlap m g / k_n.
    let overlap = 1.0 / law.k_n;
    let p = centre + DVec2::new(0.0, wall + r - overlap);
    let mut grains = Grains::new(&[(p, r)], &[(centre, wall, Kind::Floor)]);
    grains.vel[0] = DVec2::new(v0, 0.0);
    let dt = 0.01 / 20.0;
    let domain = Domain {
        width: 1e6,
        height: None,
    };
    let mut sys = System::new(grains, domain, law, dt, 1.0);
    sys.health.floor = f64::NEG_INFINITY;
    let still = PlateState {
        displacement: 0.0,
        velocity: 0.0,
    };
    // Sliding lasts t_roll = v0 / (3 mu g); sample v_x over its first 80 %.
    let t_roll = v0 / (3.0 * mu);
    let mut ts = Vec::new();
    let mut vs = Vec::new();
    while sys.time < 2.0 * t_roll {
        sys.advance(still).expect("stable sliding");
        if sys.time > 0.05 * t_roll && sys.time < 0.8 * t_roll {
            ts.push(sys.time);
            vs.push(sys.grains.vel[0].x);
        }
    }
    let fit = dem::analysis::fit_line(&ts, &vs).expect("enough samples");
    let deceleration = -fit.slope;
    assert!(
        (deceleration - mu).abs() < 0.02 * mu,
        "deceleration {deceleration:.5} g, expected mu g = {mu}"
    );
    let v_end = sys.grains.vel[0].x;
    assert!(
        (v_end - 2.0 / 3.0 * v0).abs() < 0.01 * v0,
        "rolling speed {v_end:.5}, expected {:.5}",
        2.0 / 3.0 * v0
    );
    // Rolling without slip: the contact point is at rest, v = -omega R.
    let slip = v_end + sys.grains.spin[0] * r;
    assert!(slip.abs() < 1e-3, "contact point still slips at {slip}");
}
