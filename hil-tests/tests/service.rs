//! viwod as a system service: the unit passes systemd's own checks with a low exposure
//! score, the install script stages a complete installation, and the daemon works as
//! an unprivileged user.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a panic is the failure report

use std::path::Path;
use std::process::Command;

use viwo_hil_tests::{bin, namespace, parse_hz_summary};

fn repo() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

fn have(cmd: &str) -> bool {
    Command::new("sh")
        .args(["-c", &format!("command -v {cmd}")])
        .output()
        .is_ok_and(|o| o.status.success())
}

/// The unit with ExecStart pointing at the freshly built daemon (systemd-analyze checks
/// that the binary exists).
fn unit_copy(dir: &Path) -> std::path::PathBuf {
    let unit = std::fs::read_to_string(repo().join("systemd/viwod.service")).unwrap();
    let unit = unit.replace("/usr/local/bin/viwod", bin("viwod").to_str().unwrap());
    let p = dir.join("viwod.service");
    std::fs::write(&p, unit).unwrap();
    p
}

#[test]
fn unit_passes_systemd_analyze_verify_and_security() {
    if !have("systemd-analyze") {
        assert!(
            std::env::var_os("VIWO_REQUIRE_CROSSCHECK").is_none(),
            "systemd-analyze missing (apt install systemd)"
        );
        println!("skipped: systemd-analyze not installed");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let unit = unit_copy(dir.path());
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .arg(&unit)
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&out.stderr).to_string() + &String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.trim().is_empty(),
        "systemd-analyze verify: {text}"
    );

    let out = Command::new("systemd-analyze")
        .args(["security", "--offline=yes", "--no-pager"])
        .arg(&unit)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .find(|l| l.contains("Overall exposure level"))
        .unwrap_or_else(|| panic!("no exposure line in:\n{text}"));
    let score: f64 = line
        .split(':')
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("cannot parse {line}"));
    println!("systemd-analyze security --offline=yes: {}", line.trim());
    assert!(score <= 2.0, "exposure {score} > 2.0");
    // What the daemon's devices need from the sandbox: CAN interfaces in the host's
    // network namespace, the camera's device classes, their groups.
    let text = std::fs::read_to_string(repo().join("systemd/viwod.service")).unwrap();
    let values = |key: &str| -> Vec<String> {
        text.lines()
            .filter_map(|l| l.strip_prefix(&format!("{key}=")))
            .map(str::to_string)
            .collect()
    };
    assert_eq!(values("PrivateNetwork"), ["no"], "can0 must stay visible");
    let allow = values("DeviceAllow");
    for class in [
        "char-ttyUSB",
        "char-ttyACM",
        "char-video4linux",
        "char-usb_device",
    ] {
        assert!(
            allow.iter().any(|a| a.starts_with(class)),
            "DeviceAllow {class}: {allow:?}"
        );
    }
    assert!(
        allow.iter().all(|a| !a.starts_with("/dev/shm")),
        "{allow:?}"
    );
    let groups = values("SupplementaryGroups").join(" ");
    for g in ["dialout", "video", "plugdev"] {
        assert!(
            groups.split_whitespace().any(|x| x == g),
            "group {g}: {groups}"
        );
    }
}

#[test]
fn install_script_stages_a_complete_installation() {
    let dest = tempfile::tempdir().unwrap();
    let bin_dir = bin("viwod").parent().unwrap().to_path_buf();
    let out = Command::new("bash")
        .arg(repo().join("scripts/install.sh"))
        .arg("--no-build")
        .env("DESTDIR", dest.path())
        .env("BIN_DIR", &bin_dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    for f in [
        "usr/local/bin/viwod",
        "usr/local/bin/viwo",
        "etc/viwo/viwod.toml",
        "etc/systemd/system/viwod.service",
        "etc/udev/rules.d/99-viwo.rules",
        "etc/sudoers.d/viwo",
    ] {
        assert!(dest.path().join(f).exists(), "{f} not installed");
    }
    // group viwo may run exactly the installed viwo binary as user viwo, nothing else
    let sudoers = std::fs::read_to_string(dest.path().join("etc/sudoers.d/viwo")).unwrap();
    let rules: Vec<_> = sudoers.lines().filter(|l| !l.starts_with('#')).collect();
    assert_eq!(
        rules,
        ["%viwo ALL=(viwo) NOPASSWD: /usr/local/bin/viwo"],
        "{sudoers}"
    );
    let rules =
        std::fs::read_to_string(dest.path().join("etc/udev/rules.d/99-viwo.rules")).unwrap();
    for link in ["viwo/imu", "viwo/stm32"] {
        assert!(
            rules.contains(&format!("SYMLINK+=\"{link}\"")),
            "udev rule for /dev/{link}"
        );
    }
}

#[test]
fn runs_as_an_unprivileged_user_with_iceoryx2_working() {
    // SAFETY: geteuid has no preconditions.
    let root = unsafe { libc::geteuid() } == 0;
    if !root || !have("runuser") {
        println!("skipped: needs root to switch to user nobody (CI runs as root)");
        return;
    }
    // Everything nobody needs lives in a directory it owns: the binaries (the checkout
    // may be unreadable to it), the iceoryx2 files ($VIWO_IPC_DIR) and the ptys.
    let dir = tempfile::tempdir().unwrap();
    for b in ["viwod", "viwo"] {
        std::fs::copy(bin(b), dir.path().join(b)).unwrap();
    }
    std::fs::create_dir(dir.path().join("ipc")).unwrap();
    let ok = Command::new("chown")
        .args(["-R", "nobody"])
        .arg(dir.path())
        .status()
        .unwrap();
    assert!(ok.success());
    let d = dir.path().to_str().unwrap();
    let ns = namespace("nobody");
    let as_nobody = |args: &[&str]| {
        let mut c = Command::new("runuser");
        c.args(["-u", "nobody", "--", "env"])
            .arg(format!("VIWO_IPC_DIR={d}/ipc"))
            .arg(format!("VIWO_NAMESPACE={ns}"))
            .args(args);
        c
    };
    let mut daemon = as_nobody(&[
        &format!("{d}/viwod"),
        "--sim",
        "--duration",
        "12",
        "--sim-dir",
        &format!("{d}/sim"),
    ])
    .stdout(std::process::Stdio::null())
    .stderr(std::process::Stdio::piped())
    .spawn()
    .unwrap();
    // Measure once the stream runs: the first samples after start-up arrive in a
    // burst (the pty's backlog), which a 4 s window would count as rate.
    let streaming = (0..6).any(|_| {
        as_nobody(&[&format!("{d}/viwo"), "hz", "imu", "--duration", "1"])
            .output()
            .is_ok_and(|o| o.status.success())
    });
    assert!(streaming, "no imu samples from viwod as nobody within 6 s");
    let out = as_nobody(&[&format!("{d}/viwo"), "hz", "imu", "--duration", "4"])
        .output()
        .unwrap();
    let status = daemon.wait().unwrap();
    let mut log = String::new();
    if let Some(mut e) = daemon.stderr.take() {
        use std::io::Read;
        let _ = e.read_to_string(&mut log);
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(status.success(), "viwod as nobody: {status:?}\n{log}");
    assert!(
        out.status.success(),
        "viwo hz as nobody: {stdout}{}\n{log}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (hz, n, lost) = parse_hz_summary(&stdout).unwrap();
    println!(
        "viwod and viwo as user nobody ($VIWO_IPC_DIR): imu {hz:.2} Hz ({n} messages, {lost} lost)"
    );
    assert!((hz - 200.0).abs() < 4.0);
    // the files iceoryx2 made belong to nobody, not root
    let owner = Command::new("stat")
        .args(["-c", "%U"])
        .arg(format!("{d}/ipc"))
        .output()
        .unwrap();
    assert_eq!(String::from_utf8_lossy(&owner.stdout).trim(), "nobody");
}

/// A daemon killed while it creates its bus services (SIGKILL at any moment of its start;
/// under systemd, a `systemctl restart` during an automatic restart) must not stop later
/// starts: the next daemon removes the service files the dead one began and never
/// finished. Before the fix, a kill inside that window (tens of ms wide) made every later
/// start fail with `HangsInCreation`: kills every 10 ms over the first 240 ms, each
/// followed by a start that must run and stop cleanly, hit it. A start that does not come
/// up in 20 s is killed and started again, as systemd's start timeout would (counted and
/// printed; seen about once in 240 kills here), and that start must come up.
#[test]
fn a_daemon_killed_while_starting_does_not_block_the_next_start() {
    use std::time::Duration;
    use viwo_hil_tests::Daemon;
    let ns = namespace("killed-start");
    let (mut cleaned, mut hung) = (0, 0);
    for delay_ms in (0..24).map(|i| 10 * i) {
        let mut first = Daemon::spawn(&["--sim", "--no-camera"], &ns);
        std::thread::sleep(Duration::from_millis(delay_ms));
        first.signal(libc::SIGKILL);
        assert!(first.wait_exit(Duration::from_secs(5)).is_some());
        let mut next = Daemon::spawn(&["--sim", "--no-camera"], &ns);
        if next
            .wait_for_line("viwod running", Duration::from_secs(20))
            .is_none()
        {
            hung += 1;
            println!(
                "killed {delay_ms} ms into its start: the next start did not come up in 20 s:\n{}",
                next.lines().join("\n")
            );
            next.signal(libc::SIGKILL);
            let _ = next.wait_exit(Duration::from_secs(5));
            next = Daemon::spawn(&["--sim", "--no-camera"], &ns);
            assert!(
                next.wait_for_line("viwod running", Duration::from_secs(20))
                    .is_some(),
                "killed {delay_ms} ms into its start, viwod did not start again:\n{}",
                next.lines().join("\n")
            );
        }
        next.signal(libc::SIGINT);
        let (st, _) = next
            .wait_exit(Duration::from_secs(15))
            .expect("viwod did not stop on SIGINT");
        assert!(st.success(), "after a kill at {delay_ms} ms: {st:?}");
        if next
            .lines()
            .iter()
            .any(|l| l.contains("removed service files a process that died"))
        {
            cleaned += 1;
        }
    }
    println!(
        "24 kills 0-230 ms into the start: every later start ran and stopped cleanly \
         ({cleaned} removed files a killed daemon had begun, {hung} hung and were started again)"
    );
}
