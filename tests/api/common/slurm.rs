//! A private single-node Slurm cluster for the tests: `munged`, `slurmctld` and `slurmd` in the
//! foreground as children of the test, with their own munge key and socket, `slurm.conf`,
//! state, spool and log files in a temporary directory and ports the test picks itself. It
//! stops when dropped.
//!
//! It needs root and the Debian packages `slurmctld slurmd slurm-client munge`, which
//! `.ci/test` installs; without them it fails, it does not skip.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A running cluster.
pub struct Cluster {
    dir: tempfile::TempDir,
    daemons: Vec<Child>,
    /// The node's memory as `slurmd -C` reports it (MB).
    pub memory_mb: u64,
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port()
}

fn ok(command: &mut Command) -> bool {
    command
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// Starts a private `munged` in the foreground (as root, with `--force`), with its own key,
/// socket and files in `d`: Slurm's authentication, stopped with the cluster.
fn start_munge(d: &Path) -> Child {
    use std::os::unix::fs::PermissionsExt;
    let key: Vec<u8> = (0..1024u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    let key_file = d.join("munge.key");
    std::fs::write(&key_file, key).unwrap();
    std::fs::set_permissions(&key_file, std::fs::Permissions::from_mode(0o600)).unwrap();
    let socket = d.join("munge.socket");
    let child = Command::new("munged")
        .arg("--foreground")
        .arg("--force")
        .arg("--key-file")
        .arg(&key_file)
        .arg("--socket")
        .arg(&socket)
        .arg("--pid-file")
        .arg(d.join("munged.pid"))
        .arg("--log-file")
        .arg(d.join("munged.log"))
        .arg("--seed-file")
        .arg(d.join("munged.seed"))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("munged (the munge package; .ci/test installs it)");
    let deadline = Instant::now() + Duration::from_secs(10);
    while !ok(Command::new("sh").arg("-c").arg(format!(
        "munge -S '{0}' -n | unmunge -S '{0}'",
        socket.display()
    ))) {
        assert!(Instant::now() < deadline, "munged does not answer");
        std::thread::sleep(Duration::from_millis(100));
    }
    child
}

impl Cluster {
    /// Starts the cluster and waits until its node is idle.
    ///
    /// # Panics
    /// Without root or the Slurm packages, or when the node does not come up in 60 s.
    pub fn start() -> Self {
        for tool in [
            "slurmctld",
            "slurmd",
            "sbatch",
            "scontrol",
            "scancel",
            "sinfo",
        ] {
            assert!(
                ok(Command::new("sh").args(["-c", &format!("command -v {tool}")])),
                "{tool} is not installed: .ci/test installs slurmctld slurmd slurm-client munge"
            );
        }
        // SAFETY: geteuid has no preconditions.
        assert_eq!(unsafe { libc::geteuid() }, 0, "slurmd needs root");

        let node = Command::new("slurmd")
            .arg("-C")
            .output()
            .expect("slurmd -C");
        let node = String::from_utf8_lossy(&node.stdout);
        let node_line: String = node
            .lines()
            .next()
            .expect("slurmd -C prints the node line")
            .split_whitespace()
            .filter(|kv| !kv.starts_with("UpTime="))
            .collect::<Vec<_>>()
            .join(" ");
        let memory_mb = node_line
            .split_whitespace()
            .find_map(|kv| kv.strip_prefix("RealMemory="))
            .and_then(|m| m.parse().ok())
            .expect("RealMemory in slurmd -C");

        let dir = tempfile::tempdir().expect("a temporary directory");
        let d = dir.path();
        for sub in ["state", "spool"] {
            std::fs::create_dir_all(d.join(sub)).unwrap();
        }
        let conf = format!(
            "ClusterName=ttttest\n\
             SlurmctldHost=localhost\n\
             SlurmUser=root\n\
             SlurmdUser=root\n\
             AuthType=auth/munge\n\
             AuthInfo=socket={d}/munge.socket\n\
             ProctrackType=proctrack/linuxproc\n\
             TaskPlugin=task/none\n\
             SelectType=select/cons_tres\n\
             SelectTypeParameters=CR_Core_Memory\n\
             AccountingStorageType=accounting_storage/none\n\
             JobAcctGatherType=jobacct_gather/none\n\
             MpiDefault=none\n\
             ReturnToService=2\n\
             SlurmctldPort={ctld}\n\
             SlurmdPort={node_port}\n\
             StateSaveLocation={d}/state\n\
             SlurmdSpoolDir={d}/spool\n\
             SlurmctldPidFile={d}/slurmctld.pid\n\
             SlurmdPidFile={d}/slurmd.pid\n\
             SlurmctldLogFile={d}/slurmctld.log\n\
             SlurmdLogFile={d}/slurmd.log\n\
             {node_line} State=UNKNOWN\n\
             PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP\n",
            ctld = free_port(),
            node_port = free_port(),
            d = d.display(),
        );
        std::fs::write(d.join("slurm.conf"), conf).unwrap();
        let munge = start_munge(d);
        let mut cluster = Cluster {
            dir,
            daemons: vec![munge],
            memory_mb,
        };
        for daemon in ["slurmctld", "slurmd"] {
            let mut c = Command::new(daemon);
            if daemon == "slurmctld" {
                // A fresh state: no jobs of an earlier run.
                c.arg("-c");
            }
            let child = c
                .arg("-D")
                .arg("-f")
                .arg(cluster.conf())
                .env("SLURM_CONF", cluster.conf())
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap_or_else(|e| panic!("{daemon}: {e}"));
            cluster.daemons.push(child);
        }
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let out = Command::new("sinfo")
                .args(["-h", "-o", "%t"])
                .env("SLURM_CONF", cluster.conf())
                .output()
                .expect("sinfo");
            if String::from_utf8_lossy(&out.stdout).trim() == "idle" {
                break;
            }
            assert!(
                Instant::now() < deadline,
                "the node is not idle after 60 s: {}",
                cluster.logs()
            );
            std::thread::sleep(Duration::from_millis(200));
        }
        cluster
    }

    /// The cluster's `slurm.conf` (give it as `SLURM_CONF`).
    pub fn conf(&self) -> PathBuf {
        self.dir.path().join("slurm.conf")
    }

    /// A directory inside the cluster's temporary directory, for a test's job files.
    pub fn work_dir(&self, name: &str) -> PathBuf {
        let p = self.dir.path().join("work").join(name);
        std::fs::create_dir_all(&p).unwrap();
        p
    }

    /// The daemons' logs, for a failure message.
    pub fn logs(&self) -> String {
        let read = |p: &Path| std::fs::read_to_string(p).unwrap_or_default();
        format!(
            "slurmctld.log:\n{}\nslurmd.log:\n{}",
            read(&self.dir.path().join("slurmctld.log")),
            read(&self.dir.path().join("slurmd.log"))
        )
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        // SIGTERM first, so that each daemon reaps its own helpers; SIGKILL after 10 s.
        for d in self.daemons.iter_mut().rev() {
            // SAFETY: kill has no memory preconditions; the pid is our own unreaped child.
            unsafe { libc::kill(d.id() as libc::pid_t, libc::SIGTERM) };
            let deadline = Instant::now() + Duration::from_secs(10);
            while matches!(d.try_wait(), Ok(None)) && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = d.kill();
            let _ = d.wait();
        }
    }
}
