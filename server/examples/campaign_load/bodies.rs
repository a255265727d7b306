//! What the fake workers send: a real packing prepared once, and completion bodies with a
//! real `UpliftResult` retimed for each job's scene, built once per client.

use super::*;

/// Prepares the packing of the queued packing job (claimed here), uploads it and completes
/// it; returns the packing.
pub(crate) async fn prepare_packing(http: &reqwest::Client, url: &str) -> Result<dem::Packing> {
    let job: Value = http
        .post(format!("{url}/api/jobs/claim"))
        .json(&json!({"worker": "bench", "wait_s": 5}))
        .send()
        .await?
        .json()
        .await?;
    ensure!(job["kind"] == "packing", "expected the packing job: {job}");
    let params: dem::PackingParams = serde_json::from_value(job["payload"].clone())?;
    let packing =
        tokio::task::spawn_blocking(move || dem::packing::prepare(&params, &dem::Control::none()))
            .await??;
    let hash = job["packing_hash"].as_str().unwrap_or_default();
    http.put(format!("{url}/api/packings/{hash}"))
        .body(packing.to_bytes())
        .send()
        .await?
        .error_for_status()?;
    http.post(format!("{url}/api/jobs/{}/complete", job["id"]))
        .json(&json!({"token": job["token"]}))
        .send()
        .await?
        .error_for_status()?;
    Ok(packing)
}

/// A completion body borrowing the result.
#[derive(serde::Serialize)]
pub(crate) struct Body<'a> {
    pub(crate) token: &'a Value,
    pub(crate) result: &'a dem::UpliftResult,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) next: Option<Next<'a>>,
    /// The series packed, as the real worker sends it when the claim answer asks for it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) series_f32: Option<protocol::PackedSeries>,
}

#[derive(serde::Serialize)]
pub(crate) struct Next<'a> {
    pub(crate) worker: &'a str,
}

/// `base` as the result of the claimed job's scene, as far as the coordinator checks it
/// (time step and steps).
pub(crate) fn retimed(job: &Value, base: &dem::UpliftResult) -> Result<dem::UpliftResult> {
    let scene: dem::Scene = serde_json::from_value(job["payload"].clone())?;
    let mut r = base.clone();
    r.dt = scene.time_step();
    r.steps = (scene.duration() / r.dt).ceil() as u64;
    Ok(r)
}

/// The real result `base` as the result of the claimed job ([`retimed`]); with its series
/// packed apart when the claim answer asks for it, as the worker does (worker/src/job.rs),
/// for every completion.
pub(crate) fn result_for(
    job: &Value,
    base: &dem::UpliftResult,
) -> Result<(dem::UpliftResult, Option<protocol::PackedSeries>)> {
    let mut r = retimed(job, base)?;
    let packed = (job["packed_series"] == true).then(|| {
        let packed = protocol::PackedSeries::pack(&r.series);
        r.series = dem::uplift::Series::default();
        packed
    });
    Ok((r, packed))
}

/// What every completion of a `roundtrips` client carries that does not depend on its job,
/// made once per client: the real result without its series, and the series packed and
/// encoded as the JSON string a real worker sends (every job carries the same measured
/// series). The fake workers are the load, not what is measured: this keeps their CPU,
/// which shares the machine's cores with the coordinator, off the figure. The coordinator
/// still parses, checks and stores every byte.
pub(crate) struct Prebuilt {
    /// `base` without its series.
    pub(crate) lite: dem::UpliftResult,
    /// `base`'s series packed, as a JSON string.
    pub(crate) series_json: String,
}

impl Prebuilt {
    pub(crate) fn new(base: &dem::UpliftResult) -> Result<Self> {
        let mut lite = base.clone();
        let packed = protocol::PackedSeries::pack(&lite.series);
        lite.series = dem::uplift::Series::default();
        Ok(Prebuilt {
            lite,
            series_json: serde_json::to_string(&packed)?,
        })
    }

    /// The completion body for `job` (a claim answer), with `next` when the completion
    /// claims the next job; None when the claim did not ask for a packed series.
    pub(crate) fn body(&self, job: &Value, next: Option<&str>) -> Result<Option<String>> {
        if job["packed_series"] != true {
            return Ok(None);
        }
        let r = retimed(job, &self.lite)?;
        let mut body = format!(
            "{{\"token\":{},\"result\":{}",
            job["token"],
            serde_json::to_string(&r)?
        );
        if let Some(worker) = next {
            body.push_str(&format!(",\"next\":{}", json!({ "worker": worker })));
        }
        body.push_str(",\"series_f32\":");
        body.push_str(&self.series_json);
        body.push('}');
        Ok(Some(body))
    }
}
