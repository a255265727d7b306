//! The worker's HTTP client and its secrets: TLS through rustls (no system OpenSSL; the
//! system's CA store plus an optional `--ca-file`), the bearer token, read from a file only
//! its owner can read when it does not come from the environment.

use std::path::{Path, PathBuf};
use std::time::Duration;

/// Why the client or the token could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("cannot read the CA file {path}: {source}")]
    CaRead {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("the CA file {path} holds no PEM certificate: {source}")]
    CaParse {
        path: PathBuf,
        source: reqwest::Error,
    },
    #[error("cannot build the HTTP client: {0}")]
    Build(#[from] reqwest::Error),
    #[error("the token cannot be sent in an HTTP header")]
    BadToken,
    #[error("cannot read the token file {path}: {source}")]
    TokenRead {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("the token file {path} can be read by others (mode {mode:o}); run `chmod 600 {path}`")]
    TokenShared { path: PathBuf, mode: u32 },
    #[error("the token file {path} is empty")]
    TokenEmpty { path: PathBuf },
}

/// Does the URL need TLS (`https://`)? Only `http://` and `https://` are accepted.
pub fn check_url(url: &str) -> Result<(), String> {
    if url.starts_with("http://") || url.starts_with("https://") {
        Ok(())
    } else {
        Err(format!(
            "--server must be an http:// or https:// URL, got {url:?}"
        ))
    }
}

/// A client that sends `token` as a bearer token and trusts the system's CAs plus the PEM
/// certificates of `ca_file` (a site's own CA, or a self-signed proxy certificate).
pub fn client(token: Option<&str>, ca_file: Option<&Path>) -> Result<reqwest::Client, ClientError> {
    let mut headers = reqwest::header::HeaderMap::new();
    // The protocol version on every request (protocol::version).
    headers.insert(
        protocol::version::HEADER,
        reqwest::header::HeaderValue::from(protocol::version::CURRENT),
    );
    if let Some(t) = token {
        let mut value = reqwest::header::HeaderValue::from_str(&format!("Bearer {t}"))
            .map_err(|_| ClientError::BadToken)?;
        value.set_sensitive(true);
        headers.insert(reqwest::header::AUTHORIZATION, value);
    }
    let mut builder = reqwest::Client::builder()
        .use_rustls_tls()
        .default_headers(headers)
        .connect_timeout(Duration::from_secs(5))
        .tcp_nodelay(true);
    if let Some(path) = ca_file {
        let pem = std::fs::read(path).map_err(|source| ClientError::CaRead {
            path: path.to_path_buf(),
            source,
        })?;
        let certs =
            reqwest::Certificate::from_pem_bundle(&pem).map_err(|source| ClientError::CaParse {
                path: path.to_path_buf(),
                source,
            })?;
        if certs.is_empty() {
            return Err(ClientError::CaRead {
                path: path.to_path_buf(),
                source: std::io::Error::new(std::io::ErrorKind::InvalidData, "no certificate"),
            });
        }
        for cert in certs {
            builder = builder.add_root_certificate(cert);
        }
    }
    Ok(builder.build()?)
}

/// Reads a token from a file that only its owner may read (no group or other permission
/// bits), trimmed of surrounding white space.
pub fn read_token_file(path: &Path) -> Result<String, ClientError> {
    use std::os::unix::fs::PermissionsExt;
    let meta = std::fs::metadata(path).map_err(|source| ClientError::TokenRead {
        path: path.to_path_buf(),
        source,
    })?;
    let mode = meta.permissions().mode() & 0o777;
    if mode & 0o077 != 0 {
        return Err(ClientError::TokenShared {
            path: path.to_path_buf(),
            mode,
        });
    }
    let text = std::fs::read_to_string(path).map_err(|source| ClientError::TokenRead {
        path: path.to_path_buf(),
        source,
    })?;
    let token = text.trim().to_string();
    if token.is_empty() {
        return Err(ClientError::TokenEmpty {
            path: path.to_path_buf(),
        });
    }
    Ok(token)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn a_token_file_must_be_private() {
        let dir = std::env::temp_dir().join(format!("worker-token-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("token");
        std::fs::write(&path, "s3cret\n").unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        let err = read_token_file(&path).unwrap_err().to_string();
        assert!(err.contains("chmod 600"), "{err}");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert_eq!(read_token_file(&path).unwrap(), "s3cret");
        std::fs::write(&path, " \n").unwrap();
        assert!(matches!(
            read_token_file(&path),
            Err(ClientError::TokenEmpty { .. })
        ));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_ca_file_without_certificates_is_refused() {
        let dir = std::env::temp_dir().join(format!("worker-ca-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("ca.pem");
        std::fs::write(&path, "not a certificate\n").unwrap();
        assert!(client(None, Some(&path)).is_err());
        assert!(client(None, Some(&dir.join("missing.pem"))).is_err());
        assert!(client(Some("tok"), None).is_ok());
        assert!(check_url("ftp://x").is_err());
        assert!(check_url("https://x").is_ok());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
