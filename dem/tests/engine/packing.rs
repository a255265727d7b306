//! The settled packing: density, hydrostatic stress, and its byte format.

use dem::bench::GrainOrder;
use dem::error::PackingFormatError;
use dem::neighbours::Domain;
use dem::system::System;
use dem::Packing;

use crate::fixtures::{packing_for, scene};

#[test]
fn settled_packing_is_dense_and_at_rest() {
    let p = packing_for(&scene(serde_json::json!({})));
    let st = p.stats;
    assert!(
        (0.78..=0.86).contains(&st.packing_fraction),
        "packing fraction {}",
        st.packing_fraction
    );
    // rho = phi * (grain mass per grain area) = phi * 4 / pi [m/d^3].
    let rho_expected = st.packing_fraction * 4.0 / std::f64::consts::PI;
    assert!((st.bulk_density - rho_expected).abs() < 0.02 * rho_expected);
    assert!(
        st.ke_per_grain < 1e-6,
        "kinetic energy per grain {}",
        st.ke_per_grain
    );
    // The plate at H = 10 d below the surface must keep B = 10 d of clearance from the floor.
    let h = p.params.plate_depth();
    let clearance = st.surface_height - h;
    assert!(clearance >= 10.0, "clearance {clearance} below B");
}

#[test]
fn vertical_stress_is_hydrostatic() {
    // Love-Weber stress in horizontal bands: sigma_yy = -(1/A) sum f_i,y l_y over the contacts
    // whose midpoint lies in the band; compare with rho g z at the band's depth z.
    let p = packing_for(&scene(serde_json::json!({})));
    let domain = Domain {
        width: p.width,
        height: None,
    };
    let law = p.params.contact_law();
    let sys = System::with_history(p.grains.clone(), domain, law, 5e-4, 1.0, &p.history);
    let surface = p.stats.surface_height;
    let rho = p.stats.bulk_density;
    let band = 3.0;
    let mut y = 4.0;
    let mut checked = 0;
    while y + band < surface - 3.0 {
        let mut sum = 0.0;
        for (i, _, f, l) in sys.contact_forces() {
            let mid = sys.grains.pos[i].y + 0.5 * l.y;
            if mid >= y && mid < y + band {
                sum -= f.y * l.y;
            }
        }
        let sigma = sum / (p.width * band);
        let z = surface - (y + 0.5 * band);
        let expected = rho * z;
        assert!(
            (sigma - expected).abs() < 0.15 * expected,
            "band [{y}, {}]: sigma_yy = {sigma:.3}, rho g z = {expected:.3}",
            y + band
        );
        checked += 1;
        y += band;
    }
    assert!(checked >= 3, "only {checked} bands checked");
}

#[test]
fn packing_bytes_round_trip_and_detect_corruption() {
    let p = packing_for(&scene(serde_json::json!({})));
    let bytes = p.to_bytes();
    // Compact: about 49 bytes per grain plus 16 per contact.
    assert!(bytes.len() < p.grains.len() * 49 + p.history.len() * 16 + 1024);
    let back = Packing::from_bytes(&bytes).expect("round trip");
    assert_eq!(back, p);
    assert_eq!(back.to_bytes(), bytes);

    let mut flipped = bytes.clone();
    flipped[200] ^= 1;
    assert!(matches!(
        Packing::from_bytes(&flipped),
        Err(PackingFormatError::Checksum { .. })
    ));
    assert_eq!(
        Packing::from_bytes(b"not a packing at all"),
        Err(PackingFormatError::BadMagic)
    );
    let mut future = bytes.clone();
    future[8] = 99;
    assert!(matches!(
        Packing::from_bytes(&future),
        Err(PackingFormatError::UnsupportedVersion { found: 99, .. })
    ));
    assert!(Packing::from_bytes(&bytes[..bytes.len() / 2]).is_err());
}

/// The packing's grains and contact history at dt = 5e-4 t_g, forces evaluated, not stepped.
fn at_rest(pk: &Packing) -> System {
    System::with_history(
        pk.grains.clone(),
        Domain {
            width: pk.width,
            height: None,
        },
        pk.params.contact_law(),
        5e-4,
        1.0,
        &pk.history,
    )
}

#[test]
fn a_tiled_packing_joins_its_copies_without_a_seam() {
    // The packing is periodic in x: three copies side by side must carry three times the
    // contacts, each copy's grains the same forces as the original's (to rounding of the
    // shifted positions), and stay at rest as the original does.
    let p = packing_for(&scene(serde_json::json!({})));
    let t = dem::bench::tiled(&p, 3);
    assert_eq!(t.grains.len(), 3 * p.grains.len());
    assert_eq!(t.history.len(), 3 * p.history.len());
    let (one, three) = (at_rest(&p), at_rest(&t));
    assert_eq!(three.sums.contacts, 3 * one.sums.contacts);
    let total = |s: &System| -> f64 { s.contact_forces().iter().map(|c| c.2.length()).sum() };
    let (f1, f3) = (total(&one), total(&three));
    assert!(
        (f3 - 3.0 * f1).abs() < 1e-9 * f3,
        "sum of contact forces {f3} vs 3 x {f1}"
    );
}

#[test]
fn renumbering_the_grains_changes_no_contact_and_no_force() {
    // `dem bench --order`: the same grains, numbered differently, must touch the same
    // neighbours with the same forces (to the rounding of sums taken in another order), and
    // the Morton order must be a spatial one: most listed pairs within a few hundred indices.
    let p = packing_for(&scene(serde_json::json!({})));
    let total = |s: &System| -> f64 { s.contact_forces().iter().map(|c| c.2.length()).sum() };
    let base = at_rest(&p);
    for order in [GrainOrder::Shuffled, GrainOrder::Morton] {
        let r = dem::bench::reordered(&p, order);
        assert_eq!(r.history.len(), p.history.len(), "{order:?}");
        let mut a: Vec<_> = p
            .grains
            .pos
            .iter()
            .map(|q| (q.x.to_bits(), q.y.to_bits()))
            .collect();
        let mut b: Vec<_> = r
            .grains
            .pos
            .iter()
            .map(|q| (q.x.to_bits(), q.y.to_bits()))
            .collect();
        a.sort_unstable();
        b.sort_unstable();
        assert!(a == b, "{order:?}: not the same grains");
        let s = at_rest(&r);
        assert_eq!(s.sums.contacts, base.sums.contacts, "{order:?}");
        let (f0, f1) = (total(&base), total(&s));
        assert!(
            (f1 - f0).abs() < 1e-12 * f0,
            "{order:?}: contact forces {f1} vs {f0}"
        );
        // Median index distance of a listed pair: a few grains in a spatial order, a third
        // of the grains (that of two random indices) in a shuffled one.
        let mut gaps: Vec<u32> = s.pairs.pairs.iter().map(|q| q.j - q.i).collect();
        gaps.sort_unstable();
        let median = gaps[gaps.len() / 2] as f64;
        let n = s.grains.n_free as f64;
        match order {
            GrainOrder::Morton => assert!(median < 0.02 * n, "Morton: median {median}"),
            _ => assert!(median > 0.2 * n, "shuffled: median {median}"),
        }
    }
}

#[test]
fn preparing_a_packing_costs_at_most_five_uplift_tests() {
    // Issue target: settling B = 10 d, H/B = 2 costs no more grain-steps than 5 uplift tests
    // of v_inf = 1 to 2 d (measured 0.63-0.82 over seeds 1-4; the straightforward settle
    // from a lattice costs 3), at the same packing fraction (0.80-0.81 for every protocol).
    let s = scene(
        serde_json::json!({"depth_ratio": 2.0, "stop_displacement": 2.0,
                                     "sample_interval": 0.0}),
    );
    let p = packing_for(&s);
    let r = dem::uplift::run(&s, &p, &dem::Control::none()).expect("uplift runs");
    let settle = p.stats.settle_steps as f64 * p.grains.len() as f64;
    let budget = 5.0 * r.steps as f64 * r.grains as f64;
    assert!(
        settle <= budget,
        "settling {settle:.3e} grain-steps, budget {budget:.3e}"
    );
    assert!(
        (0.795..=0.815).contains(&p.stats.packing_fraction),
        "packing fraction {}",
        p.stats.packing_fraction
    );
}
