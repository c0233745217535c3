//! The Python client (`clients/python`) against the real `ttt serve`: the package is installed
//! into a throwaway virtualenv and its pytest suite runs against a server started here, with a
//! `ttt synth` run to upload and an import root to register from.
//!
//! The virtualenv is kept under the target directory, keyed by the SHA-256 of the package's
//! `pyproject.toml` (its dependencies), so only the first run downloads them; the package
//! itself is reinstalled from a copy of its sources on every run. Without `python3` and its
//! `venv` module the test fails and says what to install (`.ci/test` installs it on Debian).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use crate::common::{Server, data_dir, token, ttt};

/// The build backend the package is reinstalled with, without build isolation (from 70.1 on,
/// setuptools builds wheels by itself).
const BUILD_BACKEND: &str = "setuptools>=70.1";

fn package_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("clients/python")
}

/// The interpreter to build the virtualenv with: `TTT_PYTHON`, else `python3`.
fn python3() -> String {
    std::env::var("TTT_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// Runs `cmd`, panicking with its output unless it succeeds.
fn run(cmd: &mut Command, what: &str) -> Output {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("{what}: cannot run {cmd:?}: {e}"));
    assert!(
        out.status.success(),
        "{what} failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Fails, saying what to install, unless `python3` runs and has `venv` and `ensurepip`
/// (Debian splits them into `python3-venv`).
fn require_python() {
    let python = python3();
    let probe = Command::new(&python)
        .args(["-c", "import venv, ensurepip, sys; print(sys.version)"])
        .output();
    let hint = "the Python client's tests need python3 with its venv module (on Debian: \
                apt-get install python3 python3-venv; .ci/test installs them)";
    match probe {
        Err(e) => panic!("{python} cannot be run ({e}): {hint}"),
        Ok(out) if !out.status.success() => panic!(
            "{python} has no venv or ensurepip module ({}): {hint}",
            String::from_utf8_lossy(&out.stderr).trim()
        ),
        Ok(_) => {}
    }
}

/// A copy of the package's sources in `dir`, so that building it leaves nothing in the tree.
fn copy_package(dir: &Path) -> PathBuf {
    fn copy_tree(from: &Path, to: &Path) {
        std::fs::create_dir_all(to).unwrap();
        for entry in std::fs::read_dir(from).unwrap() {
            let entry = entry.unwrap();
            let name = entry.file_name();
            if name == "__pycache__" || name.to_string_lossy().ends_with(".egg-info") {
                continue;
            }
            let (src, dst) = (entry.path(), to.join(&name));
            if entry.file_type().unwrap().is_dir() {
                copy_tree(&src, &dst);
            } else {
                std::fs::copy(&src, &dst).unwrap();
            }
        }
    }
    let pkg = dir.join("tidal-torque-client");
    std::fs::create_dir_all(&pkg).unwrap();
    for file in ["pyproject.toml", "README.md"] {
        std::fs::copy(package_dir().join(file), pkg.join(file)).unwrap();
    }
    copy_tree(&package_dir().join("src"), &pkg.join("src"));
    pkg
}

/// The virtualenv with the package's dependencies (its extras and pytest included) and
/// [`BUILD_BACKEND`], made once per `pyproject.toml`; `pkg` is a copy of the package to install it from the first time.
fn virtualenv(pkg: &Path) -> PathBuf {
    use sha2::{Digest, Sha256};
    let mut hasher = Sha256::new();
    hasher.update(std::fs::read(package_dir().join("pyproject.toml")).unwrap());
    hasher.update(BUILD_BACKEND);
    let key: String = hasher.finalize()[..8]
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    let venv = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("python-client-venv-{key}"));
    let ready = venv.join("ready");
    if ready.is_file() {
        return venv;
    }
    // A half-made one (an earlier run stopped mid-way) is made again.
    let _ = std::fs::remove_dir_all(&venv);
    run(
        Command::new(python3()).args(["-m", "venv"]).arg(&venv),
        "creating the virtualenv",
    );
    let spec = format!("{}[progress,png,test]", pkg.display());
    run(
        Command::new(venv.join("bin/python"))
            .args([
                "-m",
                "pip",
                "install",
                "--quiet",
                "--disable-pip-version-check",
            ])
            .args([BUILD_BACKEND, &spec]),
        "installing the Python client's dependencies",
    );
    std::fs::write(&ready, "").unwrap();
    venv
}

#[test]
fn python_client_passes_its_pytest_suite_against_a_live_server() {
    require_python();
    let (dir, data) = data_dir();
    let pkg = copy_package(dir.path());
    let venv = virtualenv(&pkg);
    let python = venv.join("bin/python");
    // This tree's client, not whatever the cached virtualenv was made with.
    run(
        Command::new(&python)
            .args([
                "-m",
                "pip",
                "install",
                "--quiet",
                "--disable-pip-version-check",
            ])
            .args(["--no-deps", "--no-build-isolation", "--force-reinstall"])
            .arg(&pkg),
        "installing the Python client",
    );

    let run_dir = dir.path().join("run");
    run(
        ttt()
            .args(["synth", "--grid", "16", "--outputs", "50,0", "--dir"])
            .arg(&run_dir),
        "ttt synth",
    );
    let roots = dir.path().join("roots");
    std::fs::create_dir_all(&roots).unwrap();
    let alice = token(&data, "alice", false);
    let roots_arg = roots.to_str().unwrap();
    let server = Server::start_with(&data, &["--workers", "2", "--import-root", roots_arg]);

    let out = Command::new(&python)
        .args(["-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider"])
        .arg(package_dir().join("tests"))
        .current_dir(dir.path())
        .env("TTT_URL", &server.url)
        .env("TTT_TOKEN", &alice)
        .env("TTT_TEST_RUN", &run_dir)
        .env("TTT_TEST_IMPORT_ROOT", &roots)
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .env_remove("TTT_CA_CERT")
        .output()
        .expect("pytest runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "the Python client's tests failed ({}):\n{stdout}\n{stderr}",
        out.status
    );
    // Every test ran: a skip here (no import root, no PNG support) would hide a gap.
    assert!(
        !stdout.contains("skipped"),
        "some of the Python client's tests were skipped:\n{stdout}"
    );
    eprintln!("{}", stdout.lines().last().unwrap_or_default());
    server.terminate();
}
