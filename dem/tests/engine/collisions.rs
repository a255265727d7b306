//! Binary collisions: restitution and duration of head-on impacts against the clipped
//! damped-oscillator solution, and oblique impacts (Chung & Ooi 2011, tests 4-5, for disks)
//! against the analytical sliding and sticking regimes.

use dem::contact::ContactLaw;
use dem::grains::{disk_mass, Grains, Kind};
use dem::neighbours::Domain;
use dem::system::{PlateState, System};
use glam::DVec2;

const STILL: PlateState = PlateState {
    displacement: 0.0,
    velocity: 0.0,
};

/// Outcome of one simulated collision.
struct Outcome {
    /// Velocity of the first grain after the contact ended [sqrt(g d)].
    v_after: DVec2,
    /// Spin of the first grain after the contact [sqrt(g/d)].
    spin_after: f64,
    /// Velocity of the second grain after (zero if prescribed).
    v2_after: DVec2,
    /// Time with a non-zero contact force [t_g].
    duration: f64,
}

/// Lets grain 0 (radius r1, velocity v1) hit grain 1 (radius r2, velocity v2, or fixed) with no
/// gravity, until the contact has ended. The grains start `gap` apart along the normal `n`.
fn collide(
    law: ContactLaw,
    gap: f64,
    (r1, v1): (f64, DVec2),
    (r2, v2, fixed): (f64, DVec2, bool),
    n: DVec2,
    dt: f64,
) -> Outcome {
    let p2 = DVec2::new(500.0, 500.0);
    let p1 = p2 - n * (r1 + r2 + gap);
    let mut grains = if fixed {
        Grains::new(&[(p1, r1)], &[(p2, r2, Kind::Floor)])
    } else {
        Grains::new(&[(p1, r1), (p2, r2)], &[])
    };
    grains.vel[0] = v1;
    if !fixed {
        grains.vel[1] = v2;
    }
    let domain = Domain {
        width: 1e6,
        height: None,
    };
    let mut sys = System::new(grains, domain, law, dt, 0.0);
    sys.health.floor = f64::NEG_INFINITY;
    let mut in_contact = 0u64;
    let mut started = false;
    for _ in 0..2_000_000 {
        sys.advance(STILL).expect("stable collision");
        // In contact while the (clipped) force is non-zero.
        if sys.sums.loaded > 0 {
            started = true;
            in_contact += 1;
        } else if started {
            break;
        }
    }
    assert!(started, "the grains never touched");
    Outcome {
        v_after: sys.grains.vel[0],
        spin_after: sys.grains.spin[0],
        v2_after: if fixed {
            DVec2::ZERO
        } else {
            sys.grains.vel[1]
        },
        duration: in_contact as f64 * dt,
    }
}

/// Paper's collision time t_c = sqrt(m / (E d)) for E = 1e4 [t_g].
const T_C: f64 = 0.01;

/// Head-on collision at relative speed 2; the gap sets the phase of first touch within a step.
fn head_on(e: f64, r1: f64, r2: f64, dt: f64, gap: f64) -> (f64, f64, f64) {
    let law = ContactLaw::new(1e4, e, 0.5);
    let n = DVec2::X;
    let out = collide(law, gap, (r1, n), (r2, -n, false), n, dt);
    let restitution = (out.v2_after - out.v_after).dot(n) / 2.0;
    let (m1, m2) = (disk_mass(r1), disk_mass(r2));
    let expected = law.contact_duration(m1 * m2 / (m1 + m2));
    (restitution, out.duration, expected)
}

/// Gaps that spread the instant of first touch evenly over one step of dt at closing speed
/// `speed` (in a packing that phase is random).
fn phases(dt: f64, speed: f64) -> impl Iterator<Item = f64> {
    (0..10).map(move |k| 0.01 + speed * dt * k as f64 / 10.0)
}

#[test]
fn head_on_restitution_is_exact_for_equal_and_unequal_disks() {
    // At the production time step t_c / 20. One collision's restitution depends on where in a
    // step the grains first touch (the dashpot force jumps there): by up to about
    // zeta omega dt / (1 + e), 3.5 % at e_r = 0.3. Averaged over that phase it is e_r.
    let dt = T_C / 20.0;
    for &e in &[0.3, 0.5, 0.7, 0.95] {
        for &(r1, r2) in &[(0.5, 0.5), (0.35, 0.65)] {
            let got: Vec<f64> = phases(dt, 2.0)
                .map(|gap| head_on(e, r1, r2, dt, gap).0)
                .collect();
            let (mean, _) = dem::analysis::mean_std(&got);
            assert!(
                (mean - e).abs() < 0.01 * e,
                "e_r = {e}, radii {r1}/{r2}: mean restitution {mean:.5} over {got:?}"
            );
            for g in &got {
                assert!(
                    (g - e).abs() < 0.05 * e,
                    "e_r = {e}: one collision gave {g}"
                );
            }
        }
    }
}

#[test]
fn head_on_duration_matches_the_clipped_oscillator() {
    for &e in &[0.3, 0.5, 0.7, 0.95] {
        for &(r1, r2) in &[(0.5, 0.5), (0.35, 0.65)] {
            let (got_e, got, expected) = head_on(e, r1, r2, T_C / 400.0, 0.01);
            assert!(
                (got - expected).abs() < 0.02 * expected,
                "e_r = {e}, radii {r1}/{r2}: duration {got:.6} vs analytic {expected:.6}"
            );
            assert!(
                (got_e - e).abs() < 0.002,
                "e_r = {e}: fine-step restitution {got_e}"
            );
        }
    }
}

#[test]
fn disk_on_the_fixed_floor_rebounds_with_e_r() {
    // A floor grain is prescribed: the effective mass is the free grain's mass.
    for &e in &[0.3, 0.5, 0.7, 0.95] {
        let law = ContactLaw::new(1e4, e, 0.5);
        let down = DVec2::new(0.0, -1.0);
        let dt = T_C / 20.0;
        let got: Vec<f64> = phases(dt, 1.0)
            .map(|gap| {
                collide(law, gap, (0.5, down), (0.5, DVec2::ZERO, true), down, dt)
                    .v_after
                    .y
            })
            .collect();
        let (mean, _) = dem::analysis::mean_std(&got);
        assert!(
            (mean - e).abs() < 0.01 * e,
            "e_r = {e}: mean rebound {mean:.5} over {got:?}"
        );
        let expected = law.contact_duration(1.0);
        let fine = collide(
            law,
            0.01,
            (0.5, down),
            (0.5, DVec2::ZERO, true),
            down,
            T_C / 400.0,
        );
        assert!(
            (fine.duration - expected).abs() < 0.02 * expected,
            "e_r = {e}: duration {} vs {expected}",
            fine.duration
        );
    }
}

/// Oblique impact of a disk (R = 0.5, M = 1) on a flat fixed wall (a fixed disk of radius
/// 1e4), normal speed 1, tangential speed tan(theta). Returns (tangential velocity after,
/// spin after).
fn oblique(mu: f64, e: f64, tan_theta: f64) -> (f64, f64) {
    let law = ContactLaw::new(1e4, e, mu);
    let wall = 1e4;
    let down = DVec2::new(0.0, -1.0);
    let v = DVec2::new(tan_theta, -1.0);
    let out = collide(
        law,
        0.01,
        (0.5, v),
        (wall, DVec2::ZERO, true),
        down,
        T_C / 100.0,
    );
    (out.v_after.x, out.spin_after)
}

#[test]
fn oblique_impacts_in_the_sliding_regime_follow_coulomb() {
    // Gross sliding throughout when tan(theta) > (1 + M R^2 / I) mu (1 + e) = 3 mu (1 + e) for a
    // disk. Then J_t = mu J_n with J_n = M (1 + e) v_n: v_t' = v_t - mu (1 + e) v_n and
    // omega' = -J_t R / I = -2 mu (1 + e) v_n / R (clockwise for a disk moving to +x on a floor).
    // The tangential spring first has to stretch to the Coulomb cap (the dashpot makes f_n jump
    // at first touch), so J_t falls short of mu J_n by the loading distance over the slip
    // distance: 2 % at twice the limit angle, under 1 % from four times on.
    let (mu, e, r) = (0.3, 0.5, 0.5);
    let limit = 3.0 * mu * (1.0 + e);
    for &(k, spin_tolerance) in &[(2.0, 0.025), (4.0, 0.01), (8.0, 0.01)] {
        let tan_theta = k * limit;
        let (vt, spin) = oblique(mu, e, tan_theta);
        let vt_expected = tan_theta - mu * (1.0 + e);
        let spin_expected = -2.0 * mu * (1.0 + e) / r;
        let e_t = vt / tan_theta;
        let e_t_expected = vt_expected / tan_theta;
        assert!(
            (e_t - e_t_expected).abs() < 0.01 * e_t_expected,
            "tan theta = {tan_theta}: tangential restitution {e_t:.5} vs {e_t_expected:.5}"
        );
        assert!(
            (spin - spin_expected).abs() < spin_tolerance * spin_expected.abs(),
            "tan theta = {tan_theta}: spin {spin:.5} vs {spin_expected:.5}"
        );
    }
}

#[test]
fn oblique_impacts_in_the_sticking_regime_follow_the_tangential_oscillator() {
    // Without sliding, the contact point's tangential velocity u = v_t + omega R oscillates
    // with omega_t = sqrt(k_t (1/M + R^2/I)) = sqrt(3 k_t / M) while the normal contact lasts
    // t*: u' = u0 cos(omega_t t*). The impulse J_t = M (u0 - u') / 3 gives
    // v_t' = v_t - J_t / M and omega' = -2 J_t / (M R).
    let (mu, e, r) = (100.0, 0.5, 0.5);
    let law = ContactLaw::new(1e4, e, mu);
    let t_star = law.contact_duration(1.0);
    let omega_t = (3.0 * law.k_t).sqrt();
    for &tan_theta in &[0.05, 0.2, 0.5] {
        let (vt, spin) = oblique(mu, e, tan_theta);
        let u_after = tan_theta * (omega_t * t_star).cos();
        let j_t = (tan_theta - u_after) / 3.0;
        let vt_expected = tan_theta - j_t;
        let spin_expected = -2.0 * j_t / r;
        assert!(
            (vt - vt_expected).abs() < 0.01 * tan_theta,
            "tan theta = {tan_theta}: v_t' {vt:.5} vs {vt_expected:.5}"
        );
        assert!(
            (spin - spin_expected).abs() < 0.02 * spin_expected.abs(),
            "tan theta = {tan_theta}: spin {spin:.5} vs {spin_expected:.5}"
        );
    }
    // With mu = 0.3 and a small angle, the rebound lies between the two regimes: the spin is
    // bounded by the Coulomb limit and by the no-slip oscillator.
    let (mu, tan_theta) = (0.3, 0.5);
    let (_, spin) = oblique(mu, e, tan_theta);
    let coulomb = 2.0 * mu * (1.0 + e) / r;
    let law = ContactLaw::new(1e4, e, mu);
    let no_slip = 2.0 * (tan_theta - tan_theta * ((3.0 * law.k_t).sqrt() * t_star).cos()) / 3.0 / r;
    assert!(
        spin.abs() <= coulomb.min(no_slip) * 1.01,
        "spin {spin} exceeds min(Coulomb {coulomb}, no-slip {no_slip})"
    );
}
