//! The peers' own code the tests run against detangle: from npm, the
//! viewers' (Foxglove's JSON-schema reader, the code Lichtblick forked, ajv
//! for JSON Schema 2020-12, and Foxglove's WebSocket client library) that
//! the live view's tests run against what detangle serves and records; from
//! PyPI, OpenCV and numpy in a virtual environment, which `bench vision`
//! times beside detangle. Pinned versions, installed once into a folder
//! outside the repository: `$DETANGLE_TEST_PEERS` (`.ci/run` makes a
//! temporary one), or `detangle-test-peers` under the system's temporary
//! directory for a developer's `cargo test`. Without npm, Python's venv or
//! their registries the tests that need them fail, saying so; they never
//! skip.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;

use serde_json::Value;

/// The packages installed as they are.
const PACKAGES: &[&str] = &[
    "ajv@8.20.0",
    "@protobufjs/base64@1.1.2",
    "@foxglove/ws-protocol@0.8.0",
    "ws@8.23.0",
];
/// The package whose unminified webpack chunk holds the app's
/// `mcap-support` modules; only that one file of it is kept.
const STUDIO_BASE: (&str, &str) = (
    "@foxglove/studio-base@1.48.0",
    "foxglove-studio-base-1.48.0.tgz",
);
/// That file, inside the package's tarball.
const CHUNK: &str = "package/assets/8790.5c6f3a8be23824eb6d67.js";

/// OpenCV and numpy, from PyPI: the versions `bench vision`'s figures in
/// docs/vision.md were measured with.
const PYTHON_PACKAGES: &[&str] = &["opencv-python-headless==5.1.0.95", "numpy==2.4.6"];

/// The folder the peers go in.
pub fn root() -> PathBuf {
    std::env::var_os("DETANGLE_TEST_PEERS")
        .map(PathBuf::from)
        .unwrap_or_else(|| std::env::temp_dir().join("detangle-test-peers"))
}

/// The folder holding every npm package, installed at the first call.
pub fn dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = root();
        install(&dir);
        dir
    })
}

/// The Python of a virtual environment holding [`PYTHON_PACKAGES`], made
/// at the first call.
pub fn opencv_python() -> &'static Path {
    static PYTHON: OnceLock<PathBuf> = OnceLock::new();
    PYTHON.get_or_init(|| {
        let venv = root().join("opencv-venv");
        let python = venv.join("bin/python");
        let stamp = venv.join("detangle-installed");
        let wanted = PYTHON_PACKAGES.join("\n");
        if std::fs::read_to_string(&stamp).is_ok_and(|s| s == wanted) {
            return python;
        }
        run(Command::new("python3").arg("-m").arg("venv").arg(&venv));
        run(Command::new(&python)
            .args([
                "-m",
                "pip",
                "install",
                "--quiet",
                "--disable-pip-version-check",
            ])
            .args(PYTHON_PACKAGES));
        std::fs::write(&stamp, wanted).unwrap();
        python
    })
}

/// Installs what is missing of [`PACKAGES`] and [`CHUNK`] into `dir`.
fn install(dir: &Path) {
    std::fs::create_dir_all(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    let stamp = dir.join("detangle-installed");
    let wanted = format!("{}\n{}\n", PACKAGES.join("\n"), STUDIO_BASE.0);
    if std::fs::read_to_string(&stamp).is_ok_and(|s| s == wanted) && dir.join(CHUNK).exists() {
        return;
    }
    let prefix = ["install", "--prefix", path(dir), "--no-audit", "--no-fund"];
    npm(dir, &[&prefix[..], PACKAGES].concat());
    npm(dir, &["pack", "--silent", STUDIO_BASE.0]);
    let tarball = dir.join(STUDIO_BASE.1);
    run(Command::new("tar")
        .arg("-xzf")
        .arg(&tarball)
        .arg("-C")
        .arg(dir)
        .arg(CHUNK));
    let _ = std::fs::remove_file(&tarball);
    std::fs::write(&stamp, wanted).unwrap();
}

fn path(dir: &Path) -> &str {
    dir.to_str().expect("the peers' folder has a UTF-8 path")
}

fn npm(dir: &Path, args: &[&str]) {
    run(Command::new("npm").args(args).current_dir(dir));
}

fn run(command: &mut Command) {
    let shown = format!("{command:?}");
    let out = command.stdin(Stdio::null()).output().unwrap_or_else(|e| {
        panic!("{shown}: {e} (the peers need Node 20 with npm, and Python 3 with venv)")
    });
    assert!(
        out.status.success(),
        "{shown} failed ({}), so the peers' code the tests run is missing \
         (is the npm registry or PyPI reachable?):\n{}{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The Node script `name` (in `tests/system/node`), given the peers'
/// folder and `input` (written to a file in `work`) as its arguments.
fn script(name: &str, input: &Value, work: &Path) -> Command {
    let script = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/system/node")
        .join(name);
    let file = work.join(format!("{name}.json"));
    std::fs::write(&file, serde_json::to_vec(input).unwrap()).unwrap();
    let mut command = Command::new("node");
    command
        .arg(script)
        .arg(dir())
        .arg(file)
        .stdin(Stdio::null());
    command
}

/// Runs the Node script `name` on `input` to its end; returns its output,
/// or panics with it if the script failed.
pub fn node(name: &str, input: &Value, work: &Path) -> String {
    let out = script(name, input, work)
        .output()
        .unwrap_or_else(|e| panic!("node {name}: {e}"));
    let said = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success(),
        "node {name} failed ({}):\n{said}",
        out.status
    );
    said
}

/// Starts the Node script `name` on `input`, its output piped.
pub fn spawn_node(name: &str, input: &Value, work: &Path) -> Child {
    script(name, input, work)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("node {name}: {e}"))
}
