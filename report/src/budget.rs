//! The error budget of an alpha row: beside its statistical sigma, the systematics the
//! project has measured (the depth study's paired runs, docs/validation/depth-runs.json),
//! and which of them the row's verdict survives.
//!
//! Each systematic is a relative shift of alpha, s = mean over seeds of alpha_variant /
//! alpha_baseline - 1 on the same packings (B = 10 d, tau = 1 t_g), with its standard error:
//! - fit window: alpha over v_inf >= 2 only against v_inf = 1-3;
//! - intercept: alpha with each seed's quasi-static F0 as intercept against F_s by formula;
//! - domain width and clearance: L/B = 16, and a clearance of 2 B, against L/B = 8, B;
//! - preparation: the straightforward packing protocol against the default;
//! - plate rule: a band 2 d thick, the grains crossing the plate line, one row, against the
//!   band 1 d thick.
//!
//! A verdict that agrees survives a systematic when the value shifted by it still agrees;
//! one that differs survives it when the shifted value still differs.

use std::collections::BTreeMap;

use dem::group_fit::{fit_group, GroupRun};
use serde_json::Value;

use crate::stats::Est;

/// One measured systematic: its name, the relative shift of alpha and its standard error.
#[derive(Clone, Debug, PartialEq)]
pub struct Systematic {
    pub name: String,
    pub shift: f64,
    pub se: f64,
}

/// What tells a depth study run's set-up apart: the plate rule, protocol and domain.
fn variant(r: &Value) -> String {
    let j = &r["job"];
    let plate = &j["options"]["plate"];
    let rule = match (plate["rule"].as_str(), plate["half_thickness"].as_f64()) {
        (Some("band"), Some(h)) if (h - 0.5).abs() > 1e-9 => {
            format!("plate rule: band {} d", 2.0 * h)
        }
        (Some("band"), _) => String::new(),
        (Some(other), _) => format!("plate rule: {other}"),
        _ => String::new(),
    };
    let s = &j["scene"];
    let mut parts = vec![rule];
    if j["protocol"].as_str().is_some_and(|p| p != "default") {
        parts.push(format!(
            "preparation: {}",
            j["protocol"].as_str().unwrap_or("")
        ));
    }
    if s["width_ratio"].as_f64() != Some(8.0) {
        parts.push(format!("domain width: L/B = {}", s["width_ratio"]));
    }
    if s["clearance_ratio"].as_f64() != Some(1.0) {
        parts.push(format!("clearance: {} B", s["clearance_ratio"]));
    }
    parts.retain(|p| !p.is_empty());
    parts.join(", ")
}

/// The systematics by H/B (as bits) measured in the depth study's runs `data` (its JSON).
pub fn from_depth_runs(data: &Value) -> BTreeMap<u64, Vec<Systematic>> {
    // (variant, H/B, tau) -> runs.
    let mut groups: BTreeMap<(String, u64, u64), Vec<GroupRun>> = BTreeMap::new();
    for r in data["runs"].as_array().into_iter().flatten() {
        let s = &r["job"]["scene"];
        let num = |v: &Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
        let key = (
            variant(r),
            num(s, "depth_ratio").to_bits(),
            num(s, "tau").to_bits(),
        );
        groups.entry(key).or_default().push(GroupRun {
            seed: s["seed"].as_u64().unwrap_or(0),
            v_inf: num(s, "v_inf"),
            f0: num(r, "f0"),
            f_s: num(r, "f_s"),
            m_h: num(r, "m_h"),
            t_w: num(r, "t_w"),
        });
    }
    let tau1 = 1.0f64.to_bits();
    let mut out: BTreeMap<u64, Vec<Systematic>> = BTreeMap::new();
    let per_seed = |runs: &[GroupRun]| -> BTreeMap<u64, (Option<f64>, Option<f64>)> {
        fit_group(runs, 1.0, &BTreeMap::new())
            .per_seed
            .into_iter()
            .map(|(s, a)| (s, (a.alpha, a.alpha_qs)))
            .collect()
    };
    let paired = |a: &BTreeMap<u64, f64>, b: &BTreeMap<u64, f64>| -> Option<(f64, f64)> {
        let e = Est::of(a.iter().filter_map(|(s, x)| b.get(s).map(|y| x / y - 1.0)));
        (e.n >= 2).then_some((e.mean, e.se))
    };
    for ((name, depth, tau), runs) in &groups {
        if !name.is_empty() || *tau != tau1 {
            continue;
        }
        let base = per_seed(runs);
        let alpha: BTreeMap<u64, f64> = base
            .iter()
            .filter_map(|(s, a)| a.0.map(|x| (*s, x)))
            .collect();
        let list = out.entry(*depth).or_default();
        // The intercept.
        let qs: BTreeMap<u64, f64> = base
            .iter()
            .filter_map(|(s, a)| a.1.map(|x| (*s, x)))
            .collect();
        if let Some((shift, se)) = paired(&qs, &alpha) {
            list.push(Systematic {
                name: "intercept: the seed's quasi-static F0".into(),
                shift,
                se,
            });
        }
        // The fit window: v_inf >= 2 only.
        let fast: Vec<GroupRun> = runs.iter().copied().filter(|r| r.v_inf >= 2.0).collect();
        let window: BTreeMap<u64, f64> = per_seed(&fast)
            .into_iter()
            .filter_map(|(s, a)| a.0.map(|x| (s, x)))
            .collect();
        if let Some((shift, se)) = paired(&window, &alpha) {
            list.push(Systematic {
                name: "fit window: v_inf >= 2 only".into(),
                shift,
                se,
            });
        }
        // The set-up variants at the same depth and tau.
        for ((other, d, t), vruns) in &groups {
            if other.is_empty() || d != depth || t != tau {
                continue;
            }
            let v: BTreeMap<u64, f64> = per_seed(vruns)
                .into_iter()
                .filter_map(|(s, a)| a.0.map(|x| (s, x)))
                .collect();
            if let Some((shift, se)) = paired(&v, &alpha) {
                list.push(Systematic {
                    name: other.clone(),
                    shift,
                    se,
                });
            }
        }
    }
    out
}

/// The budget the report uses, loaded once by `main` ([`load`]); empty when not loaded.
static BUDGET: std::sync::OnceLock<BTreeMap<u64, Vec<Systematic>>> = std::sync::OnceLock::new();

/// Loads the budget from the depth study's runs at `path`; a missing file leaves it empty
/// (the rows then say no systematic was measured).
pub fn load(path: &std::path::Path) -> anyhow::Result<()> {
    let budget = match std::fs::read_to_string(path) {
        Ok(text) => from_depth_runs(&serde_json::from_str(&text)?),
        Err(_) => BTreeMap::new(),
    };
    let _ = BUDGET.set(budget);
    Ok(())
}

/// The verdict of `ours` against the paper's `paper` (`crate::stats::verdict`), followed by
/// the budget's sentence for a system at `depth` [-].
pub fn verdict_with_budget(ours: Est, paper: f64, depth: f64) -> String {
    let sigma = (ours.se.powi(2) + ours.sd.powi(2) / 5.0).sqrt() / paper;
    let empty = BTreeMap::new();
    let (d, list) = nearest(BUDGET.get().unwrap_or(&empty), depth);
    format!(
        "{}; {}",
        crate::stats::verdict(ours, paper),
        sentence(ours.mean, paper, sigma, list, d)
    )
}

/// The systematics measured at the depth nearest to `depth` [-].
pub fn nearest(budget: &BTreeMap<u64, Vec<Systematic>>, depth: f64) -> (f64, &[Systematic]) {
    budget
        .iter()
        .min_by(|a, b| {
            (f64::from_bits(*a.0) - depth)
                .abs()
                .total_cmp(&(f64::from_bits(*b.0) - depth).abs())
        })
        .map_or((f64::NAN, &[][..]), |(d, v)| {
            (f64::from_bits(*d), v.as_slice())
        })
}

/// Which systematics a verdict on `ours` against `paper` (agreement within 2 sigma, sigma
/// [relative] combining ours and the paper's) survives: (survived, not survived), by name
/// with the shift.
pub fn survives(
    ours: f64,
    paper: f64,
    sigma_rel: f64,
    systematics: &[Systematic],
) -> (Vec<String>, Vec<String>) {
    let agrees_at = |shift: f64| ((ours * (1.0 - shift)) / paper - 1.0).abs() <= 2.0 * sigma_rel;
    let agrees = agrees_at(0.0);
    let (mut kept, mut lost) = (Vec::new(), Vec::new());
    for s in systematics {
        // Our alpha as the set-up of the systematic would give it: alpha / (1 + shift) undoes
        // a shift measured as alpha_variant / alpha_baseline - 1 ≈ shift.
        let label = format!(
            "{} ({:+.0} % ± {:.0} %)",
            s.name,
            100.0 * s.shift,
            100.0 * s.se
        );
        if agrees_at(s.shift) == agrees && agrees_at(-s.shift) == agrees {
            kept.push(label);
        } else {
            lost.push(label);
        }
    }
    (kept, lost)
}

/// The budget's sentence for a verdict: which measured systematics it survives.
pub fn sentence(
    ours: f64,
    paper: f64,
    sigma_rel: f64,
    systematics: &[Systematic],
    depth: f64,
) -> String {
    if systematics.is_empty() {
        return "no systematic measured for this system".into();
    }
    let (kept, lost) = survives(ours, paper, sigma_rel, systematics);
    let list = |v: &[String]| {
        if v.is_empty() {
            "none".to_string()
        } else {
            v.join("; ")
        }
    };
    format!(
        "systematics measured at H/B = {depth} (B = 10 d, tau = 1): survives {}; overturned by {}",
        list(&kept),
        list(&lost)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sys(name: &str, shift: f64) -> Systematic {
        Systematic {
            name: name.into(),
            shift,
            se: 0.01,
        }
    }

    #[test]
    fn a_gap_of_12_percent_is_overturned_by_a_15_percent_systematic_only() {
        // Ours 0.88 of the paper's, sigma 3 %: differs (4 sigma).
        let list = [
            sys("plate rule: row", -0.14),
            sys("plate rule: band 2 d", -0.02),
        ];
        let (kept, lost) = survives(88.0, 100.0, 0.03, &list);
        assert_eq!(kept.len(), 1, "{kept:?}");
        assert!(kept[0].starts_with("plate rule: band 2 d"));
        assert!(lost[0].starts_with("plate rule: row"), "{lost:?}");
    }

    #[test]
    fn an_agreement_survives_small_systematics_and_not_large_ones() {
        let list = [sys("intercept", -0.15), sys("crossing", 0.005)];
        let (kept, lost) = survives(101.0, 100.0, 0.03, &list);
        assert!(kept[0].starts_with("crossing") && lost[0].starts_with("intercept"));
    }
}

#[cfg(test)]
mod measured {
    use super::*;

    /// The budget read from the depth study's committed runs gives the shifts its own
    /// report (docs/validation/depth.md) states: the single-row plate -13.6 % ± 4.8 % and
    /// the quasi-static intercept 325 / 382 at H/B = 3.
    #[test]
    fn the_budget_from_the_depth_runs_matches_the_depth_study() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../docs/validation/depth-runs.json"
        );
        let data: Value = serde_json::from_str(&std::fs::read_to_string(path).expect("depth runs"))
            .expect("JSON");
        let budget = from_depth_runs(&data);
        let (d, list) = nearest(&budget, 3.0);
        assert_eq!(d, 3.0);
        let shift = |name: &str| {
            list.iter()
                .find(|s| s.name.starts_with(name))
                .unwrap_or_else(|| panic!("no {name} in {list:?}"))
                .shift
        };
        assert!((shift("plate rule: row") + 0.136).abs() < 0.02, "{list:?}");
        assert!(
            (shift("intercept") - (325.0 / 382.0 - 1.0)).abs() < 0.03,
            "{list:?}"
        );
        assert!(list.iter().any(|s| s.name.starts_with("preparation")));
        assert!(list.iter().any(|s| s.name.starts_with("domain width")));
    }
}
