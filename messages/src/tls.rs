//! TLS (rustls with the ring provider) and the broker credentials file.
//!
//! Both are read once, when a site's uplink or the depot consumer starts, so
//! that a missing or unreadable file is a clear error naming it rather than
//! a connection that keeps failing.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use rustls::pki_types::pem::PemObject as _;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};

/// Why TLS or the credentials could not be set up. Each file is named by
/// the setting that names it (e.g. `uplink.ca_file`) and its path.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SecurityError {
    #[error("cannot read {what} {path}")]
    Read {
        what: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot read {what} {path}")]
    Pem {
        what: &'static str,
        path: PathBuf,
        #[source]
        source: rustls::pki_types::pem::Error,
    },
    /// The file is readable but its content is not what the setting needs.
    #[error("{what} {path}: {problem}")]
    Content {
        what: &'static str,
        path: PathBuf,
        problem: String,
    },
    #[error("{what} {path} is refused by TLS")]
    Refused {
        what: &'static str,
        path: PathBuf,
        #[source]
        source: rustls::Error,
    },
    #[error("cannot set up TLS")]
    Tls(#[from] rustls::Error),
}

fn content_err(what: &'static str, path: &Path, problem: impl Into<String>) -> SecurityError {
    SecurityError::Content {
        what,
        path: path.to_path_buf(),
        problem: problem.into(),
    }
}

fn pem_err(
    what: &'static str,
    path: &Path,
) -> impl Fn(rustls::pki_types::pem::Error) -> SecurityError {
    move |source| SecurityError::Pem {
        what,
        path: path.to_path_buf(),
        source,
    }
}

fn refused_err(what: &'static str, path: &Path) -> impl Fn(rustls::Error) -> SecurityError {
    move |source| SecurityError::Refused {
        what,
        path: path.to_path_buf(),
        source,
    }
}

fn read_certs(
    what: &'static str,
    path: &Path,
) -> Result<Vec<CertificateDer<'static>>, SecurityError> {
    let certs = CertificateDer::pem_file_iter(path)
        .map_err(pem_err(what, path))?
        .collect::<Result<Vec<_>, _>>()
        .map_err(pem_err(what, path))?;
    if certs.is_empty() {
        return Err(content_err(what, path, "no PEM certificate in the file"));
    }
    Ok(certs)
}

/// Where the TLS material is.
#[derive(Debug, Clone, Default)]
pub struct TlsFiles {
    /// Certificate authorities that sign the broker's certificate (PEM).
    pub ca_file: PathBuf,
    /// Client certificate (chain) and its private key (PEM), if the broker
    /// authenticates clients by certificate.
    pub client: Option<(PathBuf, PathBuf)>,
}

/// Builds the rustls client configuration: only the given CAs are trusted.
pub fn tls_client_config(files: &TlsFiles) -> Result<Arc<rustls::ClientConfig>, SecurityError> {
    let mut roots = rustls::RootCertStore::empty();
    for cert in read_certs("uplink.ca_file", &files.ca_file)? {
        roots
            .add(cert)
            .map_err(refused_err("uplink.ca_file", &files.ca_file))?;
    }
    // ring rather than aws-lc-rs (rustls' default, which wants cmake and a
    // long C build on a trackside PC's toolchain); rustls marks it deprecated
    // only because it lacks post-quantum key exchange.
    #[allow(deprecated)]
    let provider = rustls::crypto::ring::default_provider();
    let builder = rustls::ClientConfig::builder_with_provider(Arc::new(provider))
        .with_safe_default_protocol_versions()?
        .with_root_certificates(roots);
    let config = match &files.client {
        Some((cert, key)) => {
            let chain = read_certs("uplink.client_cert_file", cert)?;
            let key_der = PrivateKeyDer::from_pem_file(key)
                .map_err(pem_err("uplink.client_key_file", key))?;
            builder
                .with_client_auth_cert(chain, key_der)
                .map_err(refused_err("uplink.client_key_file", key))?
        }
        None => builder.with_no_client_auth(),
    };
    Ok(Arc::new(config))
}

/// A broker login.
#[derive(Clone, PartialEq, Eq)]
pub struct Credentials {
    pub username: String,
    pub password: String,
}

impl std::fmt::Debug for Credentials {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // The password never reaches a log.
        f.debug_struct("Credentials")
            .field("username", &self.username)
            .finish_non_exhaustive()
    }
}

impl Credentials {
    /// Reads `username = "..."` and `password = "..."` from a file of its
    /// own, so that the secret never passes through the site configuration's
    /// parser or its error messages. Warns if others may read the file.
    pub fn from_file(path: &Path) -> Result<Credentials, SecurityError> {
        const WHAT: &str = "uplink.credentials_file";
        let text = std::fs::read_to_string(path).map_err(|source| SecurityError::Read {
            what: WHAT,
            path: path.to_path_buf(),
            source,
        })?;
        #[cfg(unix)]
        if let Ok(meta) = std::fs::metadata(path) {
            use std::os::unix::fs::PermissionsExt as _;
            if meta.permissions().mode() & 0o077 != 0 {
                tracing::warn!(path = %path.display(), "the credentials file is readable by other users; chmod 600 it");
            }
        }
        let mut username = None;
        let mut password = None;
        for (n, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let bad = |what: &str| content_err(WHAT, path, format!("line {}: {what}", n + 1));
            let (k, v) = line
                .split_once('=')
                .ok_or_else(|| bad("expected key = \"value\""))?;
            let v = v
                .trim()
                .strip_prefix('"')
                .and_then(|v| v.strip_suffix('"'))
                .ok_or_else(|| bad("the value must be in double quotes"))?;
            match k.trim() {
                "username" => username = Some(v.to_string()),
                "password" => password = Some(v.to_string()),
                other => return Err(bad(&format!("unknown key `{other}`"))),
            }
        }
        Ok(Credentials {
            username: username
                .ok_or_else(|| content_err(WHAT, path, "key `username` is missing"))?,
            password: password
                .ok_or_else(|| content_err(WHAT, path, "key `password` is missing"))?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str, text: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("wayside-sec-{}", uuid::Uuid::new_v4()));
        std::fs::create_dir_all(&dir).expect("dir");
        let p = dir.join(name);
        std::fs::write(&p, text).expect("write");
        p
    }

    #[test]
    fn credentials_are_read_and_problems_named_by_line() {
        let p = tmp(
            "cred",
            "# depot login\nusername = \"site-k12\"\npassword = \"s3cr=t\"\n",
        );
        let c = Credentials::from_file(&p).expect("read");
        assert_eq!(c.username, "site-k12");
        assert_eq!(c.password, "s3cr=t");
        assert!(!format!("{c:?}").contains("s3cr"), "password not in Debug");

        let p = tmp("cred", "username = site\n");
        let e = Credentials::from_file(&p)
            .expect_err("unquoted")
            .to_string();
        assert!(e.contains("line 1") && e.contains("cred"), "{e}");
        let p = tmp("cred", "username = \"a\"\n");
        let e = Credentials::from_file(&p)
            .expect_err("no password")
            .to_string();
        assert!(e.contains("password"), "{e}");
        let e = Credentials::from_file(Path::new("/nonexistent/cred"))
            .expect_err("missing")
            .to_string();
        assert!(e.contains("/nonexistent/cred"), "{e}");
    }

    #[test]
    fn a_ca_file_without_certificates_is_refused_by_name() {
        let p = tmp("ca.pem", "not a certificate\n");
        let e = tls_client_config(&TlsFiles {
            ca_file: p.clone(),
            client: None,
        })
        .expect_err("refused")
        .to_string();
        assert!(e.contains("uplink.ca_file") && e.contains("ca.pem"), "{e}");
    }
}
