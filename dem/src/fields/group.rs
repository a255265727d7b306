//! What derives from [`SCENE_FIELDS`] for one scene: its values by field name, and its fit
//! group ([`group_key`]), the canonical JSON less the fields that vary within a group.

use serde_json::{Map, Value};

use super::SCENE_FIELDS;
use crate::scene::Scene;

/// The field values of `scene` as a JSON object with every field of [`SCENE_FIELDS`]
/// (unset optional fields as `null`, flags as booleans).
pub fn scene_values(scene: &Scene) -> Map<String, Value> {
    let mut map = match serde_json::to_value(scene) {
        Ok(Value::Object(m)) => m,
        _ => Map::new(),
    };
    for f in SCENE_FIELDS {
        if !map.contains_key(f.name) {
            map.insert(f.name.to_string(), f.default_json());
        }
    }
    map
}

/// The canonical JSON of `scene` (serde's field order, the shortest round-trip form of each
/// number, unset optional fields and false flags left out) less the fields named in
/// `leave_out`.
pub(super) fn json_less(scene: &Scene, leave_out: &[&str]) -> String {
    let map = match serde_json::to_value(scene) {
        Ok(Value::Object(m)) => m,
        _ => Map::new(),
    };
    let mut out = String::from("{");
    for f in SCENE_FIELDS {
        if leave_out.contains(&f.name) {
            continue;
        }
        let Some(v) = map.get(f.name) else { continue };
        if out.len() > 1 {
            out.push(',');
        }
        out.push_str(&Value::from(f.name).to_string());
        out.push(':');
        out.push_str(&v.to_string());
    }
    out.push('}');
    out
}

/// The group of a scene: its canonical JSON less the fields that vary within a fit group
/// (`v_inf`, `seed` and `stop_after_peak_not_before`, [`SceneField::fit_group`]) and less `also` (the knob of a
/// convergence study, which varies within its groups too). With `also` None this is the fit
/// group of `F0 = F_s + alpha v_inf`, stored by the service as `group_key`.
pub fn group_key(scene: &Scene, also: Option<&str>) -> String {
    let mut leave_out: Vec<&str> = SCENE_FIELDS
        .iter()
        .filter(|f| !f.fit_group)
        .map(|f| f.name)
        .collect();
    leave_out.extend(also);
    json_less(scene, &leave_out)
}

#[cfg(test)]
mod tests {
    use super::super::tests::full_scene;
    use super::*;

    #[test]
    fn the_fit_group_leaves_out_v_inf_seed_the_guard_and_the_frames_only() {
        let a = full_scene();
        let key = group_key(&a, None);
        // The fit group is serde's text less v_inf, seed, the early stop's guard (which
        // the service derives per v_inf) and the frames' interval (a recording changes no
        // result).
        let text = serde_json::to_string(&a).unwrap();
        let guard = a
            .stop_after_peak_not_before
            .expect("the full scene sets the guard");
        let frames = a.frame_interval.expect("the full scene records frames");
        let expect = text
            .replace(&format!("\"v_inf\":{:?},", a.v_inf), "")
            .replace(&format!("\"seed\":{},", a.seed), "")
            .replace(&format!("\"stop_after_peak_not_before\":{guard:?},"), "")
            .replace(&format!("\"frame_interval\":{frames:?},"), "");
        assert_eq!(key, expect);
        let b = Scene {
            v_inf: 3.0,
            seed: 9,
            stop_after_peak_not_before: Some(guard + 1.0),
            frame_interval: Some(frames * 2.0),
            ..a.clone()
        };
        assert_eq!(group_key(&b, None), key);
        let c = Scene {
            tau: 0.5,
            ..a.clone()
        };
        assert_ne!(group_key(&c, None), key);
        let d = Scene {
            dt_fraction: 0.1,
            ..a.clone()
        };
        assert_eq!(
            group_key(&d, Some("dt_fraction")),
            group_key(&a, Some("dt_fraction"))
        );
        assert!(!group_key(&d, Some("dt_fraction")).contains("dt_fraction"));
    }
}
