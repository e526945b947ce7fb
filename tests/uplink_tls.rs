//! The uplink over TLS with a client certificate and a credentials file:
//! certificates made for the test (rcgen), a TLS front that requires a
//! client certificate signed by the test CA (rustls), and the embedded
//! broker behind it admitting only known logins.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use rcgen::{
    BasicConstraints, CertificateParams, CertifiedIssuer, DnType, IsCa, KeyPair, KeyUsagePurpose,
};
use rustls::pki_types::pem::PemObject as _;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use wayside_depot::DepotOptions;
use wayside_lab::EmbeddedBroker;
use wayside_types::config::parse_broker;

use crate::common::mqtt::{Depot, output_within, site_config};
use crate::common::{simulate, unique_namespace};

struct Pki {
    ca: PathBuf,
    other_ca: PathBuf,
    server: (PathBuf, PathBuf),
    client: (PathBuf, PathBuf),
}

fn ca(name: &str) -> CertifiedIssuer<'static, KeyPair> {
    let mut p = CertificateParams::new(Vec::<String>::new()).expect("params");
    p.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    p.distinguished_name.push(DnType::CommonName, name);
    p.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    CertifiedIssuer::self_signed(p, KeyPair::generate().expect("key")).expect("CA")
}

fn leaf(
    dir: &Path,
    name: &str,
    sans: &[&str],
    issuer: &CertifiedIssuer<'static, KeyPair>,
) -> (PathBuf, PathBuf) {
    let mut p = CertificateParams::new(sans.iter().map(|s| s.to_string()).collect::<Vec<_>>())
        .expect("params");
    p.distinguished_name.push(DnType::CommonName, name);
    let key = KeyPair::generate().expect("key");
    let cert = p.signed_by(&key, issuer).expect("sign");
    let (c, k) = (
        dir.join(format!("{name}.pem")),
        dir.join(format!("{name}.key")),
    );
    std::fs::write(&c, cert.pem()).expect("write cert");
    std::fs::write(&k, key.serialize_pem()).expect("write key");
    (c, k)
}

fn make_pki(dir: &Path) -> Pki {
    let root = ca("wayside test CA");
    let other = ca("someone else's CA");
    let pki = Pki {
        ca: dir.join("ca.pem"),
        other_ca: dir.join("other-ca.pem"),
        server: leaf(dir, "broker", &["localhost", "127.0.0.1"], &root),
        client: leaf(dir, "site-REF-K12", &["site-ref-k12.invalid"], &root),
    };
    std::fs::write(&pki.ca, root.pem()).expect("ca");
    std::fs::write(&pki.other_ca, other.pem()).expect("other ca");
    pki
}

/// A TLS front for a plain broker: requires a client certificate signed by
/// the test CA, then relays the connection.
struct TlsFront {
    port: u16,
    handshakes: Arc<AtomicU64>,
    refused: Arc<AtomicU64>,
}

impl TlsFront {
    fn start(pki: &Pki, upstream: u16) -> TlsFront {
        #[allow(deprecated)] // ring's provider: see wayside-uplink's security module.
        let provider = Arc::new(rustls::crypto::ring::default_provider());
        let mut roots = rustls::RootCertStore::empty();
        for c in CertificateDer::pem_file_iter(&pki.ca).expect("ca") {
            roots.add(c.expect("ca cert")).expect("add ca");
        }
        let verifier = rustls::server::WebPkiClientVerifier::builder_with_provider(
            Arc::new(roots),
            provider.clone(),
        )
        .build()
        .expect("verifier");
        let chain: Vec<CertificateDer<'static>> = CertificateDer::pem_file_iter(&pki.server.0)
            .expect("server cert")
            .collect::<Result<_, _>>()
            .expect("certs");
        let key = PrivateKeyDer::from_pem_file(&pki.server.1).expect("server key");
        let config = rustls::ServerConfig::builder_with_provider(provider)
            .with_safe_default_protocol_versions()
            .expect("versions")
            .with_client_cert_verifier(verifier)
            .with_single_cert(chain, key)
            .expect("server config");
        let acceptor = tokio_rustls::TlsAcceptor::from(Arc::new(config));
        let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
        let port = listener.local_addr().expect("addr").port();
        listener.set_nonblocking(true).expect("nonblocking");
        let handshakes = Arc::new(AtomicU64::new(0));
        let refused = Arc::new(AtomicU64::new(0));
        let (ok, bad) = (handshakes.clone(), refused.clone());
        std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .expect("runtime");
            rt.block_on(async move {
                let listener = tokio::net::TcpListener::from_std(listener).expect("listener");
                while let Ok((tcp, _)) = listener.accept().await {
                    let (acceptor, ok, bad) = (acceptor.clone(), ok.clone(), bad.clone());
                    tokio::spawn(async move {
                        let Ok(mut tls) = acceptor.accept(tcp).await else {
                            bad.fetch_add(1, Ordering::SeqCst);
                            return;
                        };
                        ok.fetch_add(1, Ordering::SeqCst);
                        let Ok(mut plain) =
                            tokio::net::TcpStream::connect(("127.0.0.1", upstream)).await
                        else {
                            return;
                        };
                        let _ = tokio::io::copy_bidirectional(&mut tls, &mut plain).await;
                    });
                }
            });
        });
        TlsFront {
            port,
            handshakes,
            refused,
        }
    }
}

fn replay(config: &Path, log: &Path, data: &Path, ack_timeout_s: u64) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_wayside"));
    cmd.args(["replay", "--config"])
        .arg(config)
        .arg(log)
        .args(["--ack-timeout", &ack_timeout_s.to_string()])
        .args(["--namespace", &unique_namespace("tls")])
        .arg("--data-dir")
        .arg(data);
    output_within(&mut cmd, Duration::from_secs(120))
}

fn credentials(dir: &Path, name: &str, user: &str, password: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(
        &p,
        format!("username = \"{user}\"\npassword = \"{password}\"\n"),
    )
    .expect("write");
    use std::os::unix::fs::PermissionsExt as _;
    std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).expect("chmod");
    p
}

fn tls_site(dir: &Path, front: u16, ca: &Path, pki: &Pki, creds: &Path) -> PathBuf {
    let sub = dir.join(format!("site-{}", uuid::Uuid::new_v4().simple()));
    std::fs::create_dir_all(&sub).expect("dir");
    let uplink = format!(
        "broker = \"mqtts://127.0.0.1:{front}\"\nca_file = \"{}\"\nclient_cert_file = \"{}\"\nclient_key_file = \"{}\"\ncredentials_file = \"{}\"",
        ca.display(),
        pki.client.0.display(),
        pki.client.1.display(),
        creds.display()
    );
    site_config(&sub, &[("broker = \"mqtt://127.0.0.1:1883\"", &uplink)])
}

#[test]
fn uplink_over_tls_with_client_certificate_and_credentials_reaches_the_depot() {
    let dir = tempfile::tempdir().expect("tmp");
    let pki = make_pki(dir.path());
    let (log, _) = simulate("commuter-4car-80kmh.toml", dir.path());
    let broker = EmbeddedBroker::start_with_logins(&[
        ("site-ref-k12", "k12-secret"),
        ("depot", "depot-secret"),
    ])
    .expect("broker");
    let front = TlsFront::start(&pki, broker.port);
    let mut o = DepotOptions::new(
        parse_broker(&broker.url()).expect("url"),
        dir.path().join("depot.db"),
    );
    o.credentials = Some(
        wayside_uplink::Credentials::from_file(&credentials(
            dir.path(),
            "depot.cred",
            "depot",
            "depot-secret",
        ))
        .expect("depot credentials"),
    );
    let depot = Depot::start_with(o);
    let good = credentials(dir.path(), "site.cred", "site-ref-k12", "k12-secret");

    let out = replay(
        &tls_site(dir.path(), front.port, &pki.ca, &pki, &good),
        &log,
        &dir.path().join("ok"),
        30,
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r = depot.wait_for(1, 0, Duration::from_secs(10));
    assert_eq!(r.sites[0].passes, 1);
    assert_eq!(
        r.sites[0].latest_trains[0].train_number.as_deref(),
        Some("1234M")
    );
    assert!(front.handshakes.load(Ordering::SeqCst) >= 1);

    // A broker certificate from a CA the site does not trust: no connection,
    // the report stays in the outbox (exit 3).
    let refused_before = front.refused.load(Ordering::SeqCst);
    let out = replay(
        &tls_site(dir.path(), front.port, &pki.other_ca, &pki, &good),
        &log,
        &dir.path().join("ca"),
        2,
    );
    assert_eq!(
        out.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        front.refused.load(Ordering::SeqCst) > refused_before,
        "the handshake failed"
    );

    // The wrong password: the broker refuses the login.
    let bad = credentials(dir.path(), "bad.cred", "site-ref-k12", "guess");
    let out = replay(
        &tls_site(dir.path(), front.port, &pki.ca, &pki, &bad),
        &log,
        &dir.path().join("pw"),
        2,
    );
    assert_eq!(
        out.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(depot.report().sites[0].passes, 1, "nothing else arrived");

    // A missing CA file is an error that names the setting and the file.
    let missing = dir.path().join("no-such-ca.pem");
    let out = replay(
        &tls_site(dir.path(), front.port, &missing, &pki, &good),
        &log,
        &dir.path().join("none"),
        2,
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("uplink.ca_file") && err.contains("no-such-ca.pem"),
        "{err}"
    );
}
