//! The shipped Kubernetes manifests (deploy/k8s/) parse, and name the right binaries and
//! flags: every `--flag` they pass appears in that binary's `--help`, the coordinator is one
//! replica with its SQLite file on the claimed volume and probes on `/healthz` (which the
//! real server answers), the token comes from the Secret and never from the command line,
//! and the workers are an Indexed Job pointed at the coordinator's Service.

use std::path::Path;
use std::process::Command;

use anyhow::{anyhow, ensure, Context, Result};
use serde::Deserialize;
use serde_yaml_ng::Value;
use tests::{bin, Server, TempDir};

fn documents(file: &str) -> Result<Vec<Value>> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../deploy/k8s")
        .join(file);
    let text = std::fs::read_to_string(&path).with_context(|| path.display().to_string())?;
    serde_yaml_ng::Deserializer::from_str(&text)
        .map(|d| Value::deserialize(d).map_err(|e| anyhow!("{file}: {e}")))
        .collect()
}

fn kind<'a>(docs: &'a [Value], kind: &str) -> Result<&'a Value> {
    docs.iter()
        .find(|d| d["kind"].as_str() == Some(kind))
        .ok_or_else(|| anyhow!("no {kind}"))
}

fn strings(v: &Value) -> Vec<String> {
    v.as_sequence()
        .map(|s| {
            s.iter()
                .filter_map(|x| x.as_str().map(String::from))
                .collect()
        })
        .unwrap_or_default()
}

/// Checks that every `--flag` of `args` is in the `--help` of `binary`.
fn flags_exist(binary: &str, args: &[String]) -> Result<()> {
    let help = Command::new(bin(binary)).arg("--help").output()?;
    let help = String::from_utf8_lossy(&help.stdout);
    for a in args.iter().filter(|a| a.starts_with("--")) {
        ensure!(
            help.contains(&format!("{a} ")),
            "{binary} has no {a}:\n{help}"
        );
    }
    ensure!(
        !args.iter().any(|a| a == "--token"),
        "the token must come from the Secret, not the command line"
    );
    Ok(())
}

fn token_from_secret(container: &Value) -> Result<()> {
    let env = container["env"]
        .as_sequence()
        .ok_or_else(|| anyhow!("no env"))?;
    let token = env
        .iter()
        .find(|e| e["name"].as_str() == Some("SWEEP_TOKEN"))
        .ok_or_else(|| anyhow!("no SWEEP_TOKEN"))?;
    ensure!(
        token["valueFrom"]["secretKeyRef"]["name"].as_str() == Some("sweep-token"),
        "{token:?}"
    );
    Ok(())
}

#[test]
fn the_kubernetes_manifests_parse_and_name_the_right_binaries_and_flags() -> Result<()> {
    let coord = documents("coordinator.yaml")?;
    let set = kind(&coord, "StatefulSet")?;
    ensure!(
        set["spec"]["replicas"].as_u64() == Some(1),
        "SQLite has one writer"
    );
    let pod = &set["spec"]["template"]["spec"];
    let c = &pod["containers"][0];
    ensure!(strings(&c["command"]) == ["/usr/local/bin/server"]);
    let args = strings(&c["args"]);
    flags_exist("server", &args)?;
    token_from_secret(c)?;
    let db = args
        .iter()
        .position(|a| a == "--db")
        .and_then(|i| args.get(i + 1))
        .ok_or_else(|| anyhow!("no --db"))?;
    let mount = c["volumeMounts"][0]["mountPath"].as_str().unwrap_or("");
    ensure!(
        db.starts_with(&format!("{mount}/")),
        "{db} is not on {mount}"
    );
    let claim = pod["volumes"][0]["persistentVolumeClaim"]["claimName"].as_str();
    let pvc = kind(&coord, "PersistentVolumeClaim")?;
    ensure!(claim == pvc["metadata"]["name"].as_str() && claim.is_some());
    for probe in ["readinessProbe", "livenessProbe"] {
        ensure!(
            c[probe]["httpGet"]["path"].as_str() == Some("/healthz"),
            "{probe}"
        );
    }
    let service = kind(&coord, "Service")?;
    let port = service["spec"]["ports"][0]["port"].as_u64().unwrap_or(0);

    let workers = documents("workers.yaml")?;
    let job = kind(&workers, "Job")?;
    ensure!(job["spec"]["completionMode"].as_str() == Some("Indexed"));
    let w = &job["spec"]["template"]["spec"]["containers"][0];
    ensure!(strings(&w["command"]) == ["/usr/local/bin/worker"]);
    let wargs = strings(&w["args"]);
    flags_exist("worker", &wargs)?;
    token_from_secret(w)?;
    let url = format!(
        "http://{}:{port}",
        service["metadata"]["name"].as_str().unwrap_or("")
    );
    ensure!(
        wargs.windows(2).any(|p| p[0] == "--server" && p[1] == url),
        "{wargs:?} != {url}"
    );
    ensure!(
        wargs.iter().any(|a| a == "--exit-when-idle"),
        "an Indexed Job must end"
    );

    // The probed path answers 200 on the real server.
    let dir = TempDir::new("k8s");
    let server = Server::start(&dir, &[])?;
    ensure!(server.get("/healthz")?.status == 200);
    Ok(())
}
