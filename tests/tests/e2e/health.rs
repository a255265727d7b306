//! `/healthz` proves the store usable: 200 while the job writer commits, 503 (naming the
//! writer) within about a second when it cannot, 200 again once it can.

use std::time::{Duration, Instant};

use anyhow::Result;
use tests::{wait_for, Server, TempDir};

#[test]
fn healthz_is_503_while_the_writer_cannot_commit() -> Result<()> {
    let dir = TempDir::new("health");
    let server = Server::start(&dir, &[])?;
    let a = server.get("/healthz")?;
    assert_eq!(
        (a.status, a.body["status"].as_str()),
        (200, Some("ok")),
        "{}",
        a.body
    );
    // Another process takes the file's write lock and keeps it: the job writer waits on it.
    let other = rusqlite::Connection::open(&server.db)?;
    other.execute_batch("BEGIN IMMEDIATE; INSERT INTO health (id, probed_ms) VALUES (1, 0) ON CONFLICT (id) DO UPDATE SET probed_ms = 0")?;
    // A probe that passed less than 1 s ago is reused: wait it out.
    std::thread::sleep(Duration::from_millis(1100));
    let start = Instant::now();
    let a = server.get("/healthz")?;
    let took = start.elapsed();
    assert_eq!(a.status, 503, "{}", a.body);
    assert_eq!(a.body["status"], "unavailable");
    assert!(
        a.body["error"]
            .as_str()
            .unwrap_or("")
            .contains("job writer"),
        "{}",
        a.body
    );
    assert!(took < Duration::from_millis(1800), "503 after {took:?}");
    other.execute_batch("ROLLBACK")?;
    drop(other);
    wait_for("healthz to pass again", Duration::from_secs(15), || {
        let a = server.get("/healthz").ok()?;
        (a.status == 200).then_some(())
    })?;
    Ok(())
}
