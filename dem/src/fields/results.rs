//! [`RESULT_COLUMNS`]: the measurements of an [`UpliftResult`](crate::uplift::UpliftResult) that the service stores as
//! columns of their own, each with its label, unit, type and JSON path into a result.

use serde::Serialize;
use serde_json::Value;

use super::ValueType;

/// One measurement of an [`UpliftResult`](crate::uplift::UpliftResult) stored as a column of its own (a column of the
/// service's `results` table and `runs` view, a field of its runs API and CSV).
#[derive(Clone, Copy, Debug, Serialize)]
pub struct ResultColumn {
    /// The SQL column and JSON name.
    pub name: &'static str,
    /// A label for people ("Peak drag F₀").
    pub label: &'static str,
    /// The paper's symbol, for table heads and axis titles ("F₀").
    pub symbol: &'static str,
    /// Unit in the reduced units ("-": none).
    pub unit: &'static str,
    /// Type of the value.
    #[serde(rename = "type")]
    pub value_type: ValueType,
    /// Whether it may be null (`f_post` of a test stopped before 8 d).
    pub nullable: bool,
    /// Where it is in the result's JSON (a JSON pointer: `/plate/grains`).
    pub pointer: &'static str,
    /// What it is.
    pub doc: &'static str,
}

const MEASURED: ResultColumn = ResultColumn {
    name: "",
    label: "",
    symbol: "",
    unit: "-",
    value_type: ValueType::Real,
    nullable: false,
    pointer: "",
    doc: "",
};

/// The measurements of an [`UpliftResult`](crate::uplift::UpliftResult) that the service stores as columns, in the order
/// of the `runs` view. The series, the snapshot and the rest of the result (the ledger, the
/// plate's achieved width and depth, the list builds) are stored whole, not as columns.
pub const RESULT_COLUMNS: &[ResultColumn] = &[
    ResultColumn {
        name: "f0",
        label: "Peak drag F₀",
        symbol: "F₀",
        unit: "mg",
        pointer: "/f0",
        doc: "maximum drag over the test",
        ..MEASURED
    },
    ResultColumn {
        name: "t_peak",
        label: "Time of the peak",
        symbol: "t_peak",
        unit: "t_g",
        pointer: "/t_peak",
        doc: "time of the maximum drag",
        ..MEASURED
    },
    ResultColumn {
        name: "delta_y_peak",
        label: "Displacement at the peak",
        symbol: "δy_peak",
        unit: "d",
        pointer: "/delta_y_peak",
        doc: "plate displacement at the maximum drag",
        ..MEASURED
    },
    ResultColumn {
        name: "f_post",
        label: "Post-peak drag F_post",
        symbol: "F_post",
        unit: "mg",
        nullable: true,
        pointer: "/f_post",
        doc: "mean drag over delta_y in [4 d, 8 d]; null when the test stopped before 8 d",
        ..MEASURED
    },
    ResultColumn {
        name: "f_s",
        label: "Quasi-static capacity F_s",
        symbol: "F_s",
        unit: "mg",
        pointer: "/f_s",
        doc: "N_gamma M_h g",
        ..MEASURED
    },
    ResultColumn {
        name: "m_h",
        label: "Hydrostatic mass M_h",
        symbol: "M_h",
        unit: "m",
        pointer: "/m_h",
        doc: "rho B H d with the measured density and the achieved B and H",
        ..MEASURED
    },
    ResultColumn {
        name: "n_gamma",
        label: "N_γ",
        symbol: "N_γ",
        pointer: "/n_gamma",
        doc: "1 + (H/B) tan 15 deg",
        ..MEASURED
    },
    ResultColumn {
        name: "t_w",
        label: "Wave time t_w",
        symbol: "t_w",
        unit: "t_g",
        pointer: "/t_w",
        doc: "elastic wave time (H/d) t_c with the achieved H",
        ..MEASURED
    },
    ResultColumn {
        name: "rho",
        label: "Bulk density ρ",
        symbol: "ρ",
        unit: "m/d^3",
        pointer: "/rho",
        doc: "bulk density of the packing",
        ..MEASURED
    },
    ResultColumn {
        name: "plate_grains",
        label: "Plate grains",
        symbol: "plate grains",
        value_type: ValueType::Integer,
        pointer: "/plate/grains",
        doc: "grains tagged as the plate",
        ..MEASURED
    },
    ResultColumn {
        name: "plate_mass",
        label: "Plate mass",
        symbol: "M_plate",
        unit: "m",
        pointer: "/plate/mass",
        doc: "mass of the plate",
        ..MEASURED
    },
    ResultColumn {
        name: "f_initial",
        label: "Initial drag",
        symbol: "F(0)",
        unit: "mg",
        pointer: "/f_initial",
        doc: "drag at t = 0, about minus the plate weight",
        ..MEASURED
    },
    ResultColumn {
        name: "steps",
        label: "Steps",
        symbol: "steps",
        value_type: ValueType::Integer,
        pointer: "/steps",
        doc: "time steps taken",
        ..MEASURED
    },
    ResultColumn {
        name: "dt",
        label: "Time step",
        symbol: "dt",
        unit: "t_g",
        pointer: "/dt",
        doc: "time step dt",
        ..MEASURED
    },
    ResultColumn {
        name: "grains",
        label: "Grains",
        symbol: "grains",
        value_type: ValueType::Integer,
        pointer: "/grains",
        doc: "grains in the system, free and prescribed",
        ..MEASURED
    },
    ResultColumn {
        name: "max_overlap",
        label: "Largest overlap",
        symbol: "max overlap",
        pointer: "/max_overlap",
        doc: "largest overlap over the test, as a fraction of the smaller diameter",
        ..MEASURED
    },
    ResultColumn {
        name: "wall_s",
        label: "Wall time",
        symbol: "wall",
        unit: "s",
        pointer: "/wall_s",
        doc: "wall time of the uplift test, packing excluded",
        ..MEASURED
    },
    ResultColumn {
        name: "stop_reason",
        label: "Stop",
        symbol: "stop",
        value_type: ValueType::Text,
        pointer: "/stop_reason",
        doc: "why the test ended: displacement, time or after_peak",
        ..MEASURED
    },
    ResultColumn {
        name: "warnings",
        label: "Warnings",
        symbol: "⚠",
        value_type: ValueType::TextList,
        pointer: "/warnings",
        doc: "warnings about the result (an unsafe dt_fraction run with allow_unsafe, a poor energy ledger closure); in SQL a JSON array, NULL when none",
        ..MEASURED
    },
];

/// The value of column `c` in `result` as JSON (`null` where the result has none).
pub fn result_value(result_json: &Value, c: &ResultColumn) -> Value {
    result_json
        .pointer(c.pointer)
        .cloned()
        .unwrap_or(Value::Null)
}

#[cfg(test)]
mod tests {
    use super::super::SCENE_FIELDS;
    use super::*;
    use crate::scene::Scene;

    #[test]
    fn every_result_column_is_in_a_serialised_result() {
        // A real result of a small scene (about 100 grains, 0.3 d of uplift).
        let scene = Scene {
            plate_width: 4.0,
            depth_ratio: 0.5,
            width_ratio: 3.0,
            clearance_ratio: 0.5,
            stop_displacement: 0.3,
            ..Scene::default()
        };
        let (_, result) = crate::run_scene(&scene, &crate::Control::default()).unwrap();
        let value = serde_json::to_value(&result).unwrap();
        for c in RESULT_COLUMNS {
            let v = value.pointer(c.pointer);
            let ok = match (c.value_type, v) {
                (_, None) => false,
                (_, Some(Value::Null)) => c.nullable,
                (ValueType::Real, Some(v)) => v.is_f64() || v.is_i64() || v.is_u64(),
                (ValueType::Integer, Some(v)) => v.is_u64() || v.is_i64(),
                (ValueType::Text, Some(v)) => v.is_string(),
                (ValueType::TextList, Some(v)) => v.is_array(),
                (ValueType::Bool, Some(v)) => v.is_boolean(),
            };
            assert!(ok, "{} at {}: {v:?}", c.name, c.pointer);
        }
        let names: std::collections::HashSet<&str> = RESULT_COLUMNS
            .iter()
            .map(|c| c.name)
            .chain(SCENE_FIELDS.iter().map(|f| f.name))
            .collect();
        assert_eq!(
            names.len(),
            RESULT_COLUMNS.len() + SCENE_FIELDS.len(),
            "names are unique"
        );
    }
}
