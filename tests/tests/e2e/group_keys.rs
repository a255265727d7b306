//! A database whose results were keyed under an older fit-group rule (the early stop's
//! guard inside the group, so one "group" per velocity) is keyed again at start-up, and its
//! fits drawn again: one group per tau, with both velocities.

use std::time::Duration;

use anyhow::{ensure, Context, Result};
use serde_json::{json, Value};
use tests::{Server, TempDir, Worker};

fn distinct_keys(server: &Server, id: &str) -> Result<i64> {
    server.sql_i64(&format!(
        "SELECT COUNT(DISTINCT group_key) FROM runs WHERE sweep_id = '{id}'"
    ))
}

#[test]
fn results_keyed_under_an_older_rule_are_keyed_again_and_refitted_at_start_up() -> Result<()> {
    let dir = TempDir::new("group-keys");
    let db = dir.join("db.sqlite");
    let mut server = Server::start_with_db(&dir, &db, "127.0.0.1:0", &[])?;
    let scene = json!({"plate_width": 4, "depth_ratio": 1, "width_ratio": 3,
                       "youngs_modulus": 1000});
    let id = server.submit(&json!({"name": "f0 only", "scene": scene,
        "grid": {"v_inf": [1.0, 2.0], "tau": [0.1, 1.0]}, "realizations": 2,
        "requires": ["f0"]}))?["id"]
        .as_str()
        .context("id")?
        .to_string();
    {
        let _w = Worker::start(&dir, &server, "w1", 2)?;
        server.wait_sweep(&id, Duration::from_secs(120))?;
    }
    ensure!(distinct_keys(&server, &id)? == 2, "one key per tau");
    server.terminate(Duration::from_secs(10))?;

    // The older rule: the guard (which differs per v_inf) inside the key, no rule stored,
    // and the fits that rule drew gone.
    {
        let conn = rusqlite::Connection::open(&db)?;
        let changed = conn.execute(
            "UPDATE results SET group_key = replace(group_key, '\"stop_after_peak\":1.0',
                 '\"stop_after_peak\":1.0,\"stop_after_peak_not_before\":' ||
                 (SELECT json_extract(payload, '$.stop_after_peak_not_before')
                  FROM jobs WHERE id = results.job_id))",
            [],
        )?;
        ensure!(changed == 8, "{changed} results");
        let keys: i64 =
            conn.query_row("SELECT COUNT(DISTINCT group_key) FROM results", [], |r| {
                r.get(0)
            })?;
        ensure!(
            keys == 4,
            "the older rule split the groups by v_inf: {keys} keys"
        );
        conn.execute("DELETE FROM store_meta", [])?;
        conn.execute("DELETE FROM fits", [])?;
    }
    let server = Server::start_with_db(&dir, &db, "127.0.0.1:0", &[])?;
    ensure!(
        distinct_keys(&server, &id)? == 2,
        "keyed again: one key per tau"
    );
    let fits = server.get(&format!("/api/sweeps/{id}/fits"))?.body;
    let fits = fits.as_array().context("fits")?;
    assert_eq!(fits.len(), 2, "{fits:?}");
    assert!(
        fits.iter()
            .all(|f| f["velocities"] == 2 && f["runs"] == 4 && f["alpha"].is_number()),
        "{fits:?}"
    );
    let log = std::fs::read_to_string(&server.log)?;
    ensure!(
        log.contains("fit groups made again"),
        "the start-up says what it did: {log}"
    );
    let rule: Vec<Vec<Value>> =
        server.sql("SELECT value FROM store_meta WHERE key = 'fit_group_rule'")?;
    assert_eq!(
        rule,
        vec![vec![json!(
            "v_inf,seed,stop_after_peak_not_before,frame_interval"
        )]]
    );
    Ok(())
}
