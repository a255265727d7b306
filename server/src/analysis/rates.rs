//! The rates that turn grain-steps into core-seconds, learnt from finished jobs.
//!
//! Workers report with each completion the grain-steps the job took and the CPU time of the
//! slot's threads ([`protocol::Measured`]; stored in `jobs.grain_steps`, `jobs.core_seconds`).
//! The rate of a kind (packing, uplift) and grain-count band ([`BANDS`]) is the sum of
//! grain-steps over the sum of core-seconds of its last [`WINDOW`] measured jobs; a band with
//! fewer than [`MIN_JOBS`] uses the kind's rate over all bands, and a kind without any uses
//! its prior (the `--grain-steps-per-core-second` and `--packing-grain-steps-per-core-second`
//! flags: this machine's `dem` measured 3-4e7 for uplift tests). Every estimate says which
//! it used ([`Rate::source`]).

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::error::ApiResult;
use crate::store::Db;

/// Upper edges of the grain-count bands [grains]; the last band is open.
pub const BANDS: [i64; 4] = [2_000, 4_000, 8_000, 16_000];

/// Measured jobs per kind and band that the rate averages over (the latest) [-].
pub const WINDOW: i64 = 500;

/// Measured jobs a band needs before its own rate is used [-].
pub const MIN_JOBS: i64 = 3;

/// Where a rate comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum RateSource {
    /// The configured prior: no job of this kind has reported yet.
    Prior,
    /// Measured on finished jobs of this kind, all grain counts together (the band has
    /// fewer than [`MIN_JOBS`]).
    MeasuredKind,
    /// Measured on finished jobs of this kind and grain-count band.
    MeasuredBand,
}

/// One rate an estimate used.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Rate {
    /// `packing` or `uplift`.
    pub kind: String,
    /// The grain-count band, e.g. "2000-4000" or "16000-".
    pub band: String,
    /// Grain-steps per core-second [1/s].
    pub grain_steps_per_core_second: f64,
    /// prior, measured_kind or measured_band.
    pub source: RateSource,
    /// Measured jobs behind it (0 for the prior).
    pub jobs: i64,
}

/// Index of the band of `grains`.
pub fn band_of(grains: usize) -> usize {
    BANDS
        .iter()
        .position(|&edge| (grains as i64) < edge)
        .unwrap_or(BANDS.len())
}

/// Name of band `i`.
pub fn band_name(i: usize) -> String {
    let lo = if i == 0 { 0 } else { BANDS[i - 1] };
    match BANDS.get(i) {
        Some(hi) => format!("{lo}-{hi}"),
        None => format!("{lo}-"),
    }
}

/// Sums of one kind's measured jobs.
#[derive(Clone, Debug, Default)]
struct Sums {
    grain_steps: f64,
    core_seconds: f64,
    jobs: i64,
}

/// The rates of the moment: priors and what the measured jobs say.
#[derive(Clone, Debug)]
pub struct Rates {
    prior_uplift: f64,
    prior_packing: f64,
    /// [kind][band]; kind 0 packing, 1 uplift.
    bands: [[Sums; BANDS.len() + 1]; 2],
}

fn kind_index(kind: &str) -> usize {
    usize::from(kind == "uplift")
}

impl Rates {
    /// Priors only.
    pub fn priors(uplift: f64, packing: f64) -> Rates {
        Rates {
            prior_uplift: uplift,
            prior_packing: packing,
            bands: Default::default(),
        }
    }

    /// Priors and the last [`WINDOW`] measured jobs of each kind and band.
    pub async fn load(db: &Db, uplift: f64, packing: f64) -> ApiResult<Rates> {
        let mut rates = Rates::priors(uplift, packing);
        let mut cases = String::from("CASE");
        for (i, edge) in BANDS.iter().enumerate() {
            cases.push_str(&format!(" WHEN grains < {edge} THEN {i}"));
        }
        cases.push_str(&format!(" ELSE {} END", BANDS.len()));
        let sql = format!(
            "SELECT kind, band, TOTAL(grain_steps), TOTAL(core_seconds), COUNT(*) FROM (
                 SELECT kind, {cases} AS band, grain_steps, core_seconds,
                        ROW_NUMBER() OVER (PARTITION BY kind, {cases} ORDER BY finished_ms DESC) AS n
                 FROM jobs
                 WHERE core_seconds IS NOT NULL AND core_seconds > 0 AND grain_steps > 0
                       AND grains IS NOT NULL)
             WHERE n <= {WINDOW} GROUP BY kind, band"
        );
        let rows: Vec<(String, i64, f64, f64, i64)> =
            sqlx::query_as(&sql).fetch_all(&db.reader).await?;
        for (kind, band, gs, cs, n) in rows {
            let b = usize::try_from(band).unwrap_or(0).min(BANDS.len());
            rates.bands[kind_index(&kind)][b] = Sums {
                grain_steps: gs,
                core_seconds: cs,
                jobs: n,
            };
        }
        Ok(rates)
    }

    /// The rate for a job of `kind` ("packing" or "uplift") with `grains` grains.
    pub fn rate(&self, kind: &str, grains: usize) -> Rate {
        let k = kind_index(kind);
        let b = band_of(grains);
        let own = &self.bands[k][b];
        let (value, source, jobs) = if own.jobs >= MIN_JOBS {
            (
                own.grain_steps / own.core_seconds,
                RateSource::MeasuredBand,
                own.jobs,
            )
        } else {
            let all = self.bands[k].iter().fold(Sums::default(), |a, s| Sums {
                grain_steps: a.grain_steps + s.grain_steps,
                core_seconds: a.core_seconds + s.core_seconds,
                jobs: a.jobs + s.jobs,
            });
            if all.jobs >= MIN_JOBS {
                (
                    all.grain_steps / all.core_seconds,
                    RateSource::MeasuredKind,
                    all.jobs,
                )
            } else if k == 1 {
                (self.prior_uplift, RateSource::Prior, 0)
            } else {
                (self.prior_packing, RateSource::Prior, 0)
            }
        };
        Rate {
            kind: if k == 1 { "uplift" } else { "packing" }.into(),
            band: band_name(b),
            grain_steps_per_core_second: value,
            source,
            jobs,
        }
    }

    /// The uplift rate over all bands (measured when enough jobs reported, else the prior):
    /// the single figure for work whose grain count is not known.
    pub fn uplift_overall(&self) -> f64 {
        let all = self.bands[1].iter().fold(Sums::default(), |a, s| Sums {
            grain_steps: a.grain_steps + s.grain_steps,
            core_seconds: a.core_seconds + s.core_seconds,
            jobs: a.jobs + s.jobs,
        });
        if all.jobs >= MIN_JOBS {
            all.grain_steps / all.core_seconds
        } else {
            self.prior_uplift
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bands_cover_every_grain_count_once() {
        assert_eq!(band_of(0), 0);
        assert_eq!(band_of(1_999), 0);
        assert_eq!(band_of(2_000), 1);
        assert_eq!(band_of(15_999), 3);
        assert_eq!(band_of(16_000), 4);
        assert_eq!(band_name(0), "0-2000");
        assert_eq!(band_name(4), "16000-");
    }

    #[test]
    fn a_band_uses_its_own_rate_then_the_kind_s_then_the_prior() {
        let mut r = Rates::priors(3.5e7, 2.0e7);
        assert_eq!(r.rate("uplift", 3_000).source, RateSource::Prior);
        assert_eq!(r.rate("uplift", 3_000).grain_steps_per_core_second, 3.5e7);
        assert_eq!(r.rate("packing", 3_000).grain_steps_per_core_second, 2.0e7);
        r.bands[1][1] = Sums {
            grain_steps: 3e9,
            core_seconds: 100.0,
            jobs: 5,
        };
        let own = r.rate("uplift", 3_000);
        assert_eq!(own.source, RateSource::MeasuredBand);
        assert!((own.grain_steps_per_core_second - 3e7).abs() < 1.0);
        let other = r.rate("uplift", 10_000);
        assert_eq!(other.source, RateSource::MeasuredKind);
        assert_eq!(other.jobs, 5);
        assert_eq!(r.rate("packing", 3_000).source, RateSource::Prior);
        assert!((r.uplift_overall() - 3e7).abs() < 1.0);
    }
}
