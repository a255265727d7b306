//! Validating a sweep costs O(n log n) in its values, with the job cap checked first: the
//! issue's attack (hundreds of thousands of distinct `v_inf` values, no token, on
//! `/api/sweeps/estimate`) answers 422 in milliseconds instead of a minute of CPU.

use std::time::{Duration, Instant};

use anyhow::Result;
use serde_json::json;
use tests::{tiny_scene, Server, TempDir};

#[test]
fn a_body_at_the_size_limit_is_validated_in_well_under_a_second() -> Result<()> {
    let dir = TempDir::new("validation-cost");
    let server = Server::start(&dir, &["--token", "v"])?;
    // As many distinct values as fit in the 1 MiB body: over the 100,000-job cap.
    let n = 110_000;
    let values: Vec<f64> = (0..n).map(|i| 1.0 + f64::from(i) * 1e-6).collect();
    let body = json!({"scene": tiny_scene(), "grid": {"v_inf": values}});
    assert!(
        body.to_string().len() < 1 << 20,
        "{} bytes",
        body.to_string().len()
    );
    let estimate = |body: &serde_json::Value| -> Result<(u16, serde_json::Value, Duration)> {
        let start = Instant::now();
        let resp = server
            .client()
            .post(format!("{}/api/sweeps/estimate", server.url))
            .json(body)
            .send()?;
        let status = resp.status().as_u16();
        let v: serde_json::Value = resp.json()?;
        Ok((status, v, start.elapsed()))
    };
    let (status, answer, took) = estimate(&body)?;
    eprintln!("{n} distinct values over the cap: {status} in {took:?}");
    assert_eq!(
        (status, answer["field"].as_str()),
        (422, Some("grid")),
        "{answer}"
    );
    assert!(took < Duration::from_secs(1), "{took:?}");

    // Within the cap, one duplicate at the very end: found by sorting, before any value is
    // checked against the scene.
    let mut values: Vec<f64> = (0..99_999).map(|i| 1.0 + f64::from(i) * 1e-6).collect();
    values.push(values[5]);
    let body = json!({"scene": tiny_scene(), "grid": {"v_inf": values}});
    let (status, answer, took) = estimate(&body)?;
    eprintln!("a duplicate at 99,999: {status} in {took:?}");
    assert_eq!(
        (status, answer["field"].as_str()),
        (422, Some("grid.v_inf[99999]")),
        "{answer}"
    );
    assert!(took < Duration::from_secs(1), "{took:?}");
    Ok(())
}
