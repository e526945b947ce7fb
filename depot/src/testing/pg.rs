//! A private PostgreSQL server for the depot's tests and benchmarks.

/// A PostgreSQL server of a test's own: a fresh cluster (`initdb`) in a
/// temporary directory, on a free loopback port, stopped and deleted
/// when dropped. Debian's server binaries are found under
/// `/usr/lib/postgresql/*/bin` (or `WAYSIDE_TEST_PG_BIN`). PostgreSQL
/// refuses to run as root, so under root the cluster belongs to the
/// `postgres` user and the server runs as it.
#[derive(Debug)]
pub struct PgServer {
    pub port: u16,
    bin: std::path::PathBuf,
    dir: tempfile::TempDir,
    child: Option<std::process::Child>,
    run_as: Option<(u32, u32)>,
}

fn pg_bin() -> std::path::PathBuf {
    if let Some(b) = std::env::var_os("WAYSIDE_TEST_PG_BIN").filter(|b| !b.is_empty()) {
        return b.into();
    }
    let mut found: Vec<std::path::PathBuf> = std::fs::read_dir("/usr/lib/postgresql")
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path().join("bin"))
        .filter(|b| b.join("initdb").exists())
        .collect();
    // The newest major version: the directories are named by it.
    found.sort_by_key(|p| {
        p.parent()
            .and_then(|v| v.file_name())
            .and_then(|v| v.to_str())
            .and_then(|v| v.parse::<u32>().ok())
            .unwrap_or(0)
    });
    found.pop().unwrap_or_else(|| {
        panic!(
            "no PostgreSQL server binaries under /usr/lib/postgresql/*/bin: install Debian's \
             postgresql package (scripts/test.sh does) or set WAYSIDE_TEST_PG_BIN"
        )
    })
}

fn id(args: &[&str]) -> u32 {
    let out = std::process::Command::new("id")
        .args(args)
        .output()
        .expect("run id");
    String::from_utf8_lossy(&out.stdout)
        .trim()
        .parse()
        .unwrap_or_else(|_| panic!("id {args:?} printed no number"))
}

impl PgServer {
    /// Makes the cluster and starts the server; returns once it accepts
    /// connections.
    pub fn start() -> PgServer {
        use std::os::unix::fs::PermissionsExt as _;
        let bin = pg_bin();
        let dir = tempfile::Builder::new()
            .prefix("wayside-pg-")
            .tempdir_in("/tmp")
            .expect("a directory for the cluster");
        let run_as = (id(&["-u"]) == 0).then(|| (id(&["-u", "postgres"]), id(&["-g", "postgres"])));
        if let Some((uid, gid)) = run_as {
            std::os::unix::fs::chown(dir.path(), Some(uid), Some(gid)).expect("chown the cluster");
        }
        std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o700))
            .expect("chmod the cluster");
        let mut s = PgServer {
            port: 0,
            bin,
            dir,
            child: None,
            run_as,
        };
        let out = s
            .command("initdb")
            .args([
                "-U",
                "wayside",
                "--auth=trust",
                "-E",
                "UTF8",
                "--no-sync",
                "-D",
            ])
            .arg(s.data())
            .output()
            .expect("run initdb");
        assert!(
            out.status.success(),
            "initdb failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        s.port = {
            let l = std::net::TcpListener::bind("127.0.0.1:0").expect("a free port");
            l.local_addr().expect("its address").port()
        };
        s.resume();
        s
    }

    fn data(&self) -> std::path::PathBuf {
        self.dir.path().join("data")
    }

    fn command(&self, name: &str) -> std::process::Command {
        use std::os::unix::process::CommandExt as _;
        let mut c = std::process::Command::new(self.bin.join(name));
        if let Some((uid, gid)) = self.run_as {
            c.uid(uid).gid(gid);
        }
        c.current_dir(self.dir.path());
        c
    }

    /// The connection string of the cluster's `postgres` database.
    pub fn url(&self) -> String {
        format!("postgres://wayside@127.0.0.1:{}/postgres", self.port)
    }

    /// The store at [`url`](Self::url).
    pub fn store(&self) -> crate::StoreUrl {
        crate::StoreUrl::Postgres(self.url())
    }

    /// Starts the server (again) on its port and data; returns once it
    /// accepts connections.
    pub fn resume(&mut self) {
        assert!(self.child.is_none(), "the server is running");
        self.child = Some(self.spawn());
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
        loop {
            let ready = self
                .command("pg_isready")
                .args(["-q", "-h", "127.0.0.1", "-p", &self.port.to_string()])
                .status()
                .is_ok_and(|s| s.success());
            if ready {
                return;
            }
            assert!(
                std::time::Instant::now() < deadline,
                "postgres did not accept connections on {} within 60 s",
                self.port
            );
            // A server that quit at once (the last one's processes still
            // hold its shared memory) is started again.
            if let Some(c) = self.child.as_mut()
                && c.try_wait().ok().flatten().is_some()
            {
                std::thread::sleep(std::time::Duration::from_millis(200));
                self.child = Some(self.spawn());
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
    }

    fn spawn(&self) -> std::process::Child {
        self.command("postgres")
            .arg("-D")
            .arg(self.data())
            .args(["-p", &self.port.to_string(), "-k"])
            .arg(self.dir.path())
            .args([
                "-c",
                "listen_addresses=127.0.0.1",
                "-c",
                "max_connections=60",
            ])
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("start postgres")
    }

    /// Stops the server: a fast shutdown (SIGINT: sessions ended, open
    /// transactions rolled back) or, with `crash`, an immediate one
    /// (SIGQUIT: every process quits at once, and the next start recovers
    /// from the write-ahead log as after a power cut).
    pub fn stop(&mut self, crash: bool) {
        let Some(mut child) = self.child.take() else {
            return;
        };
        let signal = if crash { "-QUIT" } else { "-INT" };
        let _ = std::process::Command::new("kill")
            .args([signal, &child.id().to_string()])
            .status();
        let _ = child.wait();
    }
}

impl Drop for PgServer {
    fn drop(&mut self) {
        self.stop(false);
    }
}
