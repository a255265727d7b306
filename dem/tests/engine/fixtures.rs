//! Shared packings: each is prepared once per test binary and reused by every test that needs
//! it (preparation is the costly part of an uplift test).

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use dem::{packing, Control, Packing, Scene};

type Cache = Mutex<HashMap<String, Arc<OnceLock<Packing>>>>;

fn cache() -> &'static Cache {
    static CACHE: OnceLock<Cache> = OnceLock::new();
    CACHE.get_or_init(|| Mutex::new(HashMap::new()))
}

/// The settled packing of `scene` (prepared on first use).
pub fn packing_for(scene: &Scene) -> Packing {
    let params = scene.packing_params();
    let key = serde_json::to_string(&params).expect("params serialise");
    let cell = {
        let mut map = cache().lock().expect("cache lock");
        map.entry(key).or_default().clone()
    };
    cell.get_or_init(|| packing::prepare(&params, &Control::none()).expect("packing settles"))
        .clone()
}

/// The paper's reference scene with B = 10 d, H/B = 1 and the given overrides (JSON object).
pub fn scene(overrides: serde_json::Value) -> Scene {
    let mut base = serde_json::to_value(Scene::default()).expect("scene serialises");
    if let (Some(b), Some(o)) = (base.as_object_mut(), overrides.as_object()) {
        for (k, v) in o {
            b.insert(k.clone(), v.clone());
        }
    }
    serde_json::from_value(base).expect("valid overrides")
}
