//! The elastic wave's travel time through the packing, measured directly.
//!
//! The elasto-inertial model takes the time for the compression wave started by the plate to
//! reach the free surface as t_w = (H/d) t_c: one grain diameter per collision time, the
//! long-wavelength speed of a chain of masses m joined by springs k = E d. A disordered 2D
//! packing need not carry it at that speed. [`measure`] gives the plate a small, smooth
//! velocity pulse, v(t) = v_p sin(pi t / T) for t < T (then rest), and follows the mean
//! vertical velocity of the grains above the plate, layer by layer, against the same packing
//! with the plate held still (the difference is the response to the pulse alone: the engine
//! is deterministic, so the residual motion of the settled packing cancels exactly). A
//! layer's arrival time is when its response first reaches a fraction of its largest value
//! (the front) and when it peaks; a straight line through arrival time against height gives
//! the wave speed, in d/t_c.

use serde::{Deserialize, Serialize};

use crate::analysis;
use crate::control::Control;
use crate::error::DemError;
use crate::grains::Kind;
use crate::packing::Packing;
use crate::scene::Scene;
use crate::system::PlateState;
use crate::uplift::{self, Options};

/// The pulse and what is watched.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pulse {
    /// Peak plate velocity v_p [sqrt(g d)]; small, so that the response is linear (the plate
    /// moves by 2 v_p T / pi, a small fraction of the static overlaps of ~1e-3 d).
    pub velocity: f64,
    /// Duration T of the half-sine pulse, in collision times t_c [-]. A few t_c keeps the
    /// pulse's frequencies below the packing's cut-off (~2 / t_c) yet short against H t_c.
    pub duration_tc: f64,
    /// Thickness of the layers watched above the plate [d].
    pub layer: f64,
    /// Fraction of a layer's largest response that marks the front's arrival [-].
    pub front_fraction: f64,
    /// How long to watch, in units of the model's t_w = (H/d) t_c [-].
    pub watch_tw: f64,
}

impl Default for Pulse {
    fn default() -> Self {
        Pulse {
            velocity: 1e-3,
            duration_tc: 4.0,
            layer: 2.0,
            front_fraction: 0.2,
            watch_tw: 4.0,
        }
    }
}

/// The response of one layer of grains above the plate.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Arrival {
    /// Mean height of the layer's grain centres above the plate's centre line [d].
    pub height: f64,
    /// Grains in the layer (centres within the plate's span, |x - L/2| <= B/2) [-].
    pub grains: usize,
    /// Time at which the layer's mean vertical velocity response first reaches
    /// `front_fraction` of its largest value [t_g] (linearly interpolated between steps).
    pub t_front: f64,
    /// Time of the largest response [t_g].
    pub t_peak: f64,
    /// Largest mean vertical velocity response of the layer [sqrt(g d)].
    pub peak: f64,
}

/// The measured travel of the pulse.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WaveMeasurement {
    /// Collision time t_c = sqrt(m / (E d)) [t_g].
    pub t_c: f64,
    /// Achieved plate depth H [d].
    pub depth: f64,
    /// The model's wave time t_w = (H/d) t_c [t_g].
    pub t_w_model: f64,
    /// One entry per layer, from the plate upwards.
    pub arrivals: Vec<Arrival>,
    /// Speed of the front from a straight-line fit of t_front against height [d/t_c]; the
    /// model assumes 1.
    pub front_speed: f64,
    /// Speed of the peak, the same way [d/t_c].
    pub peak_speed: f64,
    /// The travel time to the surface at the front speed, H / front_speed [t_g].
    pub t_w_front: f64,
    /// The travel time to the surface at the peak speed [t_g].
    pub t_w_peak: f64,
}

/// Plate velocity and displacement of the half-sine pulse at time t.
fn pulse_state(p: &Pulse, period: f64, t: f64) -> PlateState {
    use std::f64::consts::PI;
    if t >= period {
        return PlateState {
            displacement: 2.0 * p.velocity * period / PI,
            velocity: 0.0,
        };
    }
    let phase = PI * t / period;
    PlateState {
        displacement: p.velocity * period / PI * (1.0 - phase.cos()),
        velocity: p.velocity * phase.sin(),
    }
}

/// Measures the pulse's travel above the plate of `scene` in `packing` (the plate made by
/// `options`), at the scene's time step. Layers of thickness `pulse.layer` from the plate's
/// line to 1 d below the surface; the fits use the layers from the second one up (the first
/// is in the plate's near field). The scene's v_inf, tau and stop rules do not enter.
pub fn measure(
    scene: &Scene,
    packing: &Packing,
    options: &Options,
    pulse: &Pulse,
    ctl: &Control,
) -> Result<WaveMeasurement, DemError> {
    let (mut moved, plate) = uplift::initial_system(scene, packing, options, ctl)?;
    let (mut still, _) = uplift::initial_system(scene, packing, options, ctl)?;
    let t_c = scene.collision_time();
    let t_w_model = plate.depth * t_c;
    let period = pulse.duration_tc * t_c;
    let dt = moved.dt;
    let steps = ((pulse.watch_tw * t_w_model + period) / dt).ceil() as u64;
    // Layers, by the grains' positions at t = 0.
    let g = &moved.grains;
    let centre = 0.5 * moved.domain.width;
    let half = 0.5 * plate.width;
    let n_layers = ((plate.depth - 1.0) / pulse.layer).floor().max(0.0) as usize;
    let mut members: Vec<Vec<usize>> = vec![Vec::new(); n_layers];
    for k in 0..g.n_free {
        if g.kind[k] != Kind::Free || (g.pos[k].x - centre).abs() > half {
            continue;
        }
        let h = g.pos[k].y - plate.height;
        if h < 0.0 {
            continue;
        }
        let layer = (h / pulse.layer) as usize;
        if layer < n_layers {
            members[layer].push(k);
        }
    }
    let heights: Vec<f64> = members
        .iter()
        .map(|m| m.iter().map(|&k| g.pos[k].y - plate.height).sum::<f64>() / m.len().max(1) as f64)
        .collect();
    let mut series: Vec<Vec<f64>> = vec![Vec::with_capacity(steps as usize); n_layers];
    let at_rest = PlateState {
        displacement: 0.0,
        velocity: 0.0,
    };
    for n in 1..=steps {
        let t = n as f64 * dt;
        moved.advance(pulse_state(pulse, period, t))?;
        still.advance(at_rest)?;
        for (layer, m) in members.iter().enumerate() {
            let sum: f64 = m
                .iter()
                .map(|&k| moved.grains.vel[k].y - still.grains.vel[k].y)
                .sum();
            series[layer].push(sum / m.len().max(1) as f64);
        }
        if n % 1000 == 0 {
            if ctl.cancelled() {
                return Err(DemError::Cancelled { step: n, time: t });
            }
            ctl.report(n as f64 / steps as f64);
        }
    }
    let mut arrivals = Vec::new();
    for (layer, s) in series.iter().enumerate() {
        if members[layer].is_empty() {
            continue;
        }
        let (k_peak, peak) =
            s.iter()
                .copied()
                .enumerate()
                .fold(
                    (0, f64::NEG_INFINITY),
                    |b, (k, v)| if v > b.1 { (k, v) } else { b },
                );
        let level = pulse.front_fraction * peak;
        let k_front = s.iter().position(|&v| v >= level).unwrap_or(k_peak);
        // Interpolate the crossing between the step before and the crossing step.
        let t_of = |k: usize| (k + 1) as f64 * dt;
        let t_front = if k_front == 0 {
            t_of(0)
        } else {
            let (a, b) = (s[k_front - 1], s[k_front]);
            t_of(k_front - 1) + dt * ((level - a) / (b - a)).clamp(0.0, 1.0)
        };
        arrivals.push(Arrival {
            height: heights[layer],
            grains: members[layer].len(),
            t_front,
            t_peak: t_of(k_peak),
            peak,
        });
    }
    let fit_speed = |pick: fn(&Arrival) -> f64| -> f64 {
        let used: Vec<&Arrival> = arrivals.iter().skip(1).collect();
        let hs: Vec<f64> = used.iter().map(|a| a.height).collect();
        let ts: Vec<f64> = used.iter().map(|a| pick(a)).collect();
        analysis::fit_line(&hs, &ts)
            .filter(|f| f.slope > 0.0)
            .map_or(f64::NAN, |f| t_c / f.slope)
    };
    let front_speed = fit_speed(|a| a.t_front);
    let peak_speed = fit_speed(|a| a.t_peak);
    Ok(WaveMeasurement {
        t_c,
        depth: plate.depth,
        t_w_model,
        t_w_front: t_w_model / front_speed,
        t_w_peak: t_w_model / peak_speed,
        front_speed,
        peak_speed,
        arrivals,
    })
}
