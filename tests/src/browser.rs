//! A small WebDriver client (W3C protocol over HTTP, with `reqwest`) that drives Debian's
//! headless `chromium` through `chromedriver` (package `chromium-driver`). Only what the page
//! tests need: open a URL, run a script, resize, screenshot, read the browser's console log.
//!
//! Both programs must be installed (`.ci/run` installs them); a missing one is an error that
//! says so, never a skipped test.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use serde_json::{json, Value};

use crate::TempDir;

/// Where Debian puts the browser and its driver.
pub const CHROMIUM: &str = "/usr/bin/chromium";
pub const CHROMEDRIVER: &str = "/usr/bin/chromedriver";

/// A headless chromium session.
pub struct Browser {
    http: reqwest::blocking::Client,
    /// `http://127.0.0.1:PORT/session/ID`.
    session: String,
    driver: Child,
    _profile: TempDir,
}

fn free_port() -> Result<u16> {
    Ok(TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

fn find(path: &str, package: &str) -> Result<PathBuf> {
    let p = PathBuf::from(path);
    if !p.exists() {
        bail!(
            "{path} is missing: install it with `apt-get update && apt-get install -y {package}` \
             (.ci/run does this); the page tests need a real browser"
        );
    }
    Ok(p)
}

impl Browser {
    /// Starts chromedriver on a free loopback port and a headless chromium session with a
    /// fresh profile and the window size given.
    pub fn start(width: u32, height: u32) -> Result<Browser> {
        let chromium = find(CHROMIUM, "chromium")?;
        let chromedriver = find(CHROMEDRIVER, "chromium-driver")?;
        let port = free_port()?;
        let profile = TempDir::new("chromium-profile");
        let driver = Command::new(chromedriver)
            .arg(format!("--port={port}"))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .context("spawning chromedriver")?;
        let http = reqwest::blocking::Client::builder()
            .timeout(Duration::from_secs(60))
            .build()?;
        let base = format!("http://127.0.0.1:{port}");
        let mut browser = Browser {
            http,
            session: String::new(),
            driver,
            _profile: profile,
        };
        crate::wait_for("chromedriver to listen", Duration::from_secs(20), || {
            let r = browser.http.get(format!("{base}/status")).send().ok()?;
            let v: Value = r.json().ok()?;
            v["value"]["ready"].as_bool().filter(|r| *r)
        })?;
        let args = vec![
            "--headless".to_string(),
            "--no-sandbox".into(),
            "--disable-gpu".into(),
            "--disable-quic".into(),
            "--no-first-run".into(),
            "--disable-background-networking".into(),
            "--disable-component-update".into(),
            "--disable-sync".into(),
            "--disable-dev-shm-usage".into(),
            format!("--user-data-dir={}", browser._profile.0.display()),
            format!("--window-size={width},{height}"),
        ];
        let caps = json!({"capabilities": {"alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": {"binary": chromium, "args": args},
            "goog:loggingPrefs": {"browser": "ALL"},
        }}});
        let r = browser
            .http
            .post(format!("{base}/session"))
            .json(&caps)
            .send()
            .context("creating a WebDriver session")?;
        let v: Value = r.json()?;
        let id = v["value"]["sessionId"]
            .as_str()
            .ok_or_else(|| anyhow!("chromedriver refused the session: {v}"))?;
        browser.session = format!("{base}/session/{id}");
        browser.resize(width, height)?;
        Ok(browser)
    }

    fn command(&self, method: reqwest::Method, path: &str, body: Option<Value>) -> Result<Value> {
        let url = format!("{}{path}", self.session);
        let mut req = self.http.request(method, &url);
        if let Some(b) = body {
            req = req.json(&b);
        }
        let resp = req.send().with_context(|| format!("WebDriver {path}"))?;
        let status = resp.status();
        let v: Value = resp
            .json()
            .with_context(|| format!("WebDriver {path}: not JSON"))?;
        if !status.is_success() {
            bail!("WebDriver {path}: {status}: {}", v["value"]);
        }
        Ok(v["value"].clone())
    }

    /// Opens a URL (returns once the document has loaded).
    pub fn goto(&self, url: &str) -> Result<()> {
        self.command(reqwest::Method::POST, "/url", Some(json!({ "url": url })))?;
        Ok(())
    }

    /// Runs a script's body (`return ...;`) in the page with `arguments`, returns its value.
    pub fn execute(&self, script: &str, args: Value) -> Result<Value> {
        self.command(
            reqwest::Method::POST,
            "/execute/sync",
            Some(json!({ "script": script, "args": args })),
        )
    }

    /// Evaluates a JavaScript expression.
    pub fn eval(&self, expression: &str) -> Result<Value> {
        self.execute(&format!("return ({expression});"), json!([]))
    }

    /// Polls a JavaScript expression until it is truthy; returns its value.
    pub fn wait_until(&self, what: &str, expression: &str, timeout: Duration) -> Result<Value> {
        let start = Instant::now();
        loop {
            let v = self.eval(expression)?;
            let truthy = match &v {
                Value::Null => false,
                Value::Bool(b) => *b,
                Value::Number(n) => n.as_f64() != Some(0.0),
                Value::String(s) => !s.is_empty(),
                _ => true,
            };
            if truthy {
                return Ok(v);
            }
            if start.elapsed() > timeout {
                bail!("timed out after {timeout:?} waiting for {what} ({expression})");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Sets the window's outer size.
    pub fn resize(&self, width: u32, height: u32) -> Result<()> {
        self.command(
            reqwest::Method::POST,
            "/window/rect",
            Some(json!({ "width": width, "height": height })),
        )?;
        Ok(())
    }

    /// Saves a PNG of the viewport.
    pub fn screenshot(&self, path: &Path) -> Result<()> {
        let v = self.command(reqwest::Method::GET, "/screenshot", None)?;
        let b64 = v.as_str().ok_or_else(|| anyhow!("screenshot: no data"))?;
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir)?;
        }
        std::fs::write(path, base64_decode(b64)?)
            .with_context(|| format!("writing {}", path.display()))?;
        Ok(())
    }

    /// The browser's console log since the last call: `[{level, message, timestamp}]`.
    pub fn console_log(&self) -> Result<Vec<Value>> {
        let v = self.command(
            reqwest::Method::POST,
            "/se/log",
            Some(json!({ "type": "browser" })),
        )?;
        Ok(v.as_array().cloned().unwrap_or_default())
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        if !self.session.is_empty() {
            let _ = self.http.delete(&self.session).send();
        }
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}

/// Standard base64 (the screenshot's encoding).
fn base64_decode(text: &str) -> Result<Vec<u8>> {
    let mut out = Vec::with_capacity(text.len() * 3 / 4);
    let (mut acc, mut bits) = (0u32, 0u32);
    for c in text.bytes() {
        let v = match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            b'=' | b'\n' | b'\r' => continue,
            _ => bail!("not base64: byte {c}"),
        };
        acc = (acc << 6) | u32::from(v);
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
            acc &= (1 << bits) - 1;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    #[test]
    fn base64_decodes() {
        assert_eq!(super::base64_decode("aGVsbG8=").unwrap(), b"hello");
        assert_eq!(super::base64_decode("AAEC").unwrap(), vec![0, 1, 2]);
    }
}
