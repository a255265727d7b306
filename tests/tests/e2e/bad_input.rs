//! A table of bad requests: each is a 4xx naming the field at fault, and the database is
//! unchanged.

use anyhow::Result;
use serde_json::{json, Value};
use tests::{tiny_scene, Server, TempDir};

/// One bad request.
struct Case {
    name: &'static str,
    method: &'static str,
    path: String,
    /// Raw body (JSON unless `content_type` says otherwise).
    body: Vec<u8>,
    content_type: &'static str,
    status: u16,
    field: &'static str,
}

fn sweep(name: &'static str, def: Value, status: u16, field: &'static str) -> Case {
    raw(name, def.to_string(), status, field)
}

fn raw(name: &'static str, body: String, status: u16, field: &'static str) -> Case {
    Case {
        name,
        method: "POST",
        path: "/api/sweeps".into(),
        body: body.into_bytes(),
        content_type: "application/json",
        status,
        field,
    }
}

fn call(
    name: &'static str,
    method: &'static str,
    path: String,
    status: u16,
    field: &'static str,
) -> Case {
    Case {
        name,
        method,
        path,
        body: Vec::new(),
        content_type: "application/json",
        status,
        field,
    }
}

fn snapshot(server: &Server) -> Result<Vec<Vec<Value>>> {
    server.sql(
        "SELECT (SELECT COUNT(*) FROM sweeps), (SELECT group_concat(state) FROM sweeps),
                (SELECT COUNT(*) FROM jobs), (SELECT COUNT(*) FROM sweep_jobs),
                (SELECT COUNT(*) FROM packings), (SELECT COUNT(*) FROM job_events),
                (SELECT COUNT(*) FROM results)",
    )
}

#[test]
fn bad_input_is_a_4xx_naming_the_field_and_changes_nothing() -> Result<()> {
    let dir = TempDir::new("bad-input");
    let server = Server::start(&dir, &["--max-jobs", "50"])?;
    let good = json!({"name": "ok", "scene": tiny_scene(), "grid": {"v_inf": [1.0]}});
    let cancelled = server.submit(&good)?["id"].as_str().unwrap().to_string();
    assert_eq!(
        server
            .post(&format!("/api/sweeps/{cancelled}/cancel"), &json!({}))?
            .status,
        200
    );
    let before = snapshot(&server)?;

    let with = |patch: Value| {
        let mut d = good.clone();
        for (k, v) in patch.as_object().unwrap() {
            d[k] = v.clone();
        }
        d
    };
    let scene_with = |field: &str, v: Value| {
        let mut s = tiny_scene();
        s[field] = v;
        with(json!({ "scene": s }))
    };
    let unknown = "00000000-0000-4000-8000-000000000000";
    let cases = vec![
        raw("invalid JSON", "{\"grid\": ".into(), 400, "body"),
        raw("trailing garbage", format!("{good} x"), 400, "body"),
        raw("not an object", "[1, 2]".into(), 400, "body"),
        raw(
            "NaN literal",
            r#"{"grid": {"v_inf": [NaN]}}"#.into(),
            400,
            "grid.v_inf[0]",
        ),
        raw(
            "infinite number",
            r#"{"grid": {"v_inf": [1e999]}}"#.into(),
            400,
            "grid.v_inf[0]",
        ),
        sweep(
            "missing grid",
            json!({"name": "x", "scene": tiny_scene()}),
            400,
            "grid",
        ),
        sweep("empty grid", with(json!({"grid": {}})), 422, "grid"),
        sweep(
            "empty value list",
            with(json!({"grid": {"v_inf": []}})),
            422,
            "grid.v_inf",
        ),
        sweep(
            "grid not an object",
            with(json!({"grid": [1]})),
            400,
            "grid",
        ),
        sweep(
            "grid values not a list",
            with(json!({"grid": {"v_inf": 1}})),
            400,
            "grid.v_inf",
        ),
        sweep(
            "string NaN",
            with(json!({"grid": {"v_inf": ["NaN"]}})),
            400,
            "grid.v_inf[0]",
        ),
        sweep(
            "negative v_inf",
            with(json!({"grid": {"v_inf": [1, -1]}})),
            422,
            "grid.v_inf[1]",
        ),
        sweep(
            "zero tau",
            with(json!({"grid": {"tau": [0]}})),
            422,
            "grid.tau[0]",
        ),
        sweep(
            "dt_fraction too large",
            with(json!({"grid": {"dt_fraction": [0.9]}})),
            422,
            "grid.dt_fraction[0]",
        ),
        sweep(
            "duplicate grid value",
            with(json!({"grid": {"v_inf": [1, 1]}})),
            422,
            "grid.v_inf[1]",
        ),
        sweep(
            "unknown grid field",
            with(json!({"grid": {"speed": [1]}})),
            400,
            "grid.speed",
        ),
        sweep(
            "seed in grid",
            with(json!({"grid": {"seed": [1, 2]}})),
            422,
            "grid.seed",
        ),
        sweep(
            "unknown top-level field",
            with(json!({"colour": "red"})),
            400,
            "colour",
        ),
        sweep(
            "unknown scene field",
            scene_with("colour", json!(1)),
            400,
            "scene.colour",
        ),
        sweep(
            "scene not an object",
            with(json!({"scene": 3})),
            400,
            "scene",
        ),
        sweep(
            "wrong type in scene",
            scene_with("plate_width", json!("wide")),
            400,
            "scene.plate_width",
        ),
        sweep(
            "negative modulus",
            scene_with("youngs_modulus", json!(-5)),
            422,
            "scene.youngs_modulus",
        ),
        sweep(
            "negative stop_time",
            scene_with("stop_time", json!(-1)),
            422,
            "scene.stop_time",
        ),
        sweep(
            "negative seed",
            scene_with("seed", json!(-1)),
            400,
            "scene.seed",
        ),
        sweep("wrong type name", with(json!({"name": 5})), 400, "name"),
        sweep(
            "name too long",
            with(json!({"name": "n".repeat(201)})),
            422,
            "name",
        ),
        sweep(
            "zero realizations",
            with(json!({"realizations": 0})),
            422,
            "realizations",
        ),
        sweep(
            "negative realizations",
            with(json!({"realizations": -1})),
            400,
            "realizations",
        ),
        sweep(
            "fractional realizations",
            with(json!({"realizations": 1.5})),
            400,
            "realizations",
        ),
        sweep(
            "too many jobs",
            with(
                json!({"grid": {"v_inf": [0.5, 1, 2, 3, 4, 5, 6, 7], "tau": [0.1, 1, 2, 3]}, "realizations": 2}),
            ),
            422,
            "grid",
        ),
        raw(
            "huge body",
            format!("{{\"name\": \"{}\"}}", "x".repeat((1 << 20) + (64 << 10))),
            413,
            "body",
        ),
        Case {
            content_type: "text/plain",
            ..raw(
                "not declared as JSON",
                good.to_string(),
                415,
                "content-type",
            )
        },
        call(
            "unknown sweep id",
            "GET",
            format!("/api/sweeps/{unknown}"),
            404,
            "id",
        ),
        call(
            "malformed UUID",
            "GET",
            "/api/sweeps/not-a-uuid".into(),
            400,
            "id",
        ),
        call(
            "malformed UUID in runs",
            "GET",
            "/api/sweeps/12345/runs".into(),
            400,
            "id",
        ),
        call(
            "unknown sweep fits",
            "GET",
            format!("/api/sweeps/{unknown}/fits"),
            404,
            "id",
        ),
        call(
            "cancel twice",
            "POST",
            format!("/api/sweeps/{cancelled}/cancel"),
            409,
            "id",
        ),
        call(
            "cancel unknown sweep",
            "POST",
            format!("/api/sweeps/{unknown}/cancel"),
            404,
            "id",
        ),
        call(
            "malformed run id",
            "GET",
            "/api/runs/abc/series".into(),
            400,
            "id",
        ),
        call("unknown run", "GET", "/api/runs/999999".into(), 404, "id"),
        Case {
            body: br#"{"token": 1, "progress": 0.5}"#.to_vec(),
            ..call(
                "heartbeat unknown job",
                "POST",
                "/api/jobs/999999/heartbeat".into(),
                404,
                "id",
            )
        },
        Case {
            body: br#"{"token": "x"}"#.to_vec(),
            ..call(
                "complete with a bad token type",
                "POST",
                "/api/jobs/1/complete".into(),
                400,
                "token",
            )
        },
        Case {
            body: br#"{"worker": ""}"#.to_vec(),
            ..call(
                "claim without a worker name",
                "POST",
                "/api/jobs/claim".into(),
                422,
                "worker",
            )
        },
        Case {
            body: b"{}".to_vec(),
            ..call(
                "claim missing worker",
                "POST",
                "/api/jobs/claim".into(),
                400,
                "worker",
            )
        },
        call(
            "malformed packing hash",
            "GET",
            "/api/packings/xyz".into(),
            400,
            "hash",
        ),
        Case {
            body: b"not a packing".to_vec(),
            content_type: "application/octet-stream",
            ..call(
                "upload garbage packing",
                "PUT",
                format!("/api/packings/{}", "a".repeat(64)),
                400,
                "body",
            )
        },
    ];
    assert!(cases.len() >= 25);
    let mut failures = Vec::new();
    for c in &cases {
        let url = format!("{}{}", server.url, c.path);
        let req = match c.method {
            "GET" => server.client().get(&url),
            "PUT" => server.client().put(&url),
            _ => server.client().post(&url),
        };
        let req = if c.body.is_empty() && c.method == "POST" {
            req.header("content-type", "application/json").body("{}")
        } else if c.body.is_empty() {
            req
        } else {
            req.header("content-type", c.content_type)
                .body(c.body.clone())
        };
        let resp = req.send()?;
        let status = resp.status().as_u16();
        let body: Value = serde_json::from_str(&resp.text()?).unwrap_or(Value::Null);
        let field = body["field"].as_str().unwrap_or("");
        let has_message = body["error"].as_str().is_some_and(|e| !e.is_empty());
        if status != c.status || field != c.field || !has_message {
            failures.push(format!(
                "{}: expected {} {:?}, got {status} {body}",
                c.name, c.status, c.field
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases wrong:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
    assert_eq!(snapshot(&server)?, before, "the database changed");
    Ok(())
}
