//! Reaching the system service's bus from a login shell.
//!
//! viwod under systemd keeps its iceoryx2 files in `/run/viwo/iceoryx2`
//! ([`viwo_bus::SERVICE_IPC_DIR`], the unit's `RuntimeDirectory`, mode 0770, user and
//! group `viwo`). iceoryx2 0.10 creates every file readable by its owner only, and a
//! segment one user creates cannot be opened by another: a bus is shared by one uid.
//! So the tools run as the directory's owner:
//!
//! - the owner itself, or `$VIWO_IPC_DIR` set, or no service directory: as they are;
//! - root: drops to the owner (uid, gid, its groups) before touching the bus;
//! - a member of group `viwo`: runs itself again as the owner through
//!   `sudo -n -u viwo` (the rule `scripts/install.sh` puts in `/etc/sudoers.d/viwo`
//!   allows exactly this binary, without a password);
//! - anyone else cannot even enter `/run/viwo`: refused with what to ask for, instead of
//!   silently using iceoryx2's global `/tmp/iceoryx2`, where no daemon publishes.

use std::ffi::{CString, OsStr, OsString};
use std::io;
use std::os::unix::fs::MetadataExt;
use std::path::Path;

use anyhow::{Context, Result, bail};

/// What to do before using the bus.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BusAccess {
    /// Use it as this process is.
    Direct,
    /// Root: become the directory's owner in this process.
    BecomeOwner {
        /// The owner's uid.
        uid: u32,
        /// The directory's gid.
        gid: u32,
    },
    /// Run this command again as the owner through sudo.
    Sudo {
        /// The owner's uid.
        uid: u32,
    },
    /// Not allowed: the message says why and what to ask for.
    Refused(String),
}

/// The decision for a process with effective uid `euid`, from `$VIWO_IPC_DIR` (`env`)
/// and what `stat` of the service directory gave (`(uid, gid)` of its owner).
pub fn decide(
    env: Option<&OsStr>,
    service: &Path,
    stat: io::Result<(u32, u32)>,
    euid: u32,
    user: &str,
) -> BusAccess {
    if env.is_some_and(|d| !d.is_empty()) {
        return BusAccess::Direct;
    }
    match stat {
        Ok((uid, _)) if uid == euid => BusAccess::Direct,
        Ok((uid, gid)) if euid == 0 => BusAccess::BecomeOwner { uid, gid },
        Ok((uid, _)) => BusAccess::Sudo { uid },
        Err(e) if e.kind() == io::ErrorKind::PermissionDenied => {
            let group = service
                .parent()
                .and_then(|p| std::fs::metadata(p).ok())
                .map_or_else(|| "viwo".to_string(), |m| group_name(m.gid()));
            BusAccess::Refused(format!(
                "the viwod service's bus ({}) is open to members of group {group} only, and \
                 {user} is not one (or joined since logging in): an administrator adds you \
                 with `sudo usermod -aG {group} {user}`, then log in again",
                service.display()
            ))
        }
        // No service here (or not readable for another reason): iceoryx2's default,
        // as for `viwod --sim` started by hand.
        Err(_) => BusAccess::Direct,
    }
}

/// Carries out [`decide`] for this process: returns when the bus can be used as it is
/// now (after dropping root to the owner if needed); replaces the process with
/// `sudo -n -u OWNER this-binary ARGS` for a member; an error when refused.
///
/// # Errors
///
/// Refused access, a failed privilege drop, or sudo that does not allow this user to
/// run the tools as the owner.
pub fn ensure_bus_access(namespace: &str) -> Result<()> {
    let service = Path::new(viwo_bus::SERVICE_IPC_DIR);
    let env = std::env::var_os(viwo_bus::IPC_DIR_ENV);
    let stat = std::fs::metadata(service).map(|m| (m.uid(), m.gid()));
    // SAFETY: geteuid has no preconditions and cannot fail.
    let euid = unsafe { libc::geteuid() };
    let me = user_name(euid);
    match decide(env.as_deref(), service, stat, euid, &me) {
        BusAccess::Direct => Ok(()),
        BusAccess::Refused(why) => bail!("{why}"),
        BusAccess::BecomeOwner { uid, gid } => become_user(uid, gid),
        BusAccess::Sudo { uid } => {
            let owner = user_name(uid);
            let exe = std::env::current_exe().context("the path of this binary")?;
            let allowed = std::process::Command::new("sudo")
                .args(["-n", "-l", "-u", &owner])
                .arg(&exe)
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::null())
                .status()
                .is_ok_and(|s| s.success());
            if !allowed {
                bail!(
                    "the viwod service's bus ({}) belongs to user {owner}; the tools run as \
                     {owner} through sudo, and sudo does not allow {me} to run {} as {owner} \
                     without a password (scripts/install.sh installs that rule for group \
                     viwo in /etc/sudoers.d/viwo; sudo must be installed)",
                    service.display(),
                    exe.display()
                );
            }
            // exec returns only when it failed
            let err = std::os::unix::process::CommandExt::exec(&mut sudo_command(
                &owner, &exe, namespace,
            ));
            Err(anyhow::Error::new(err)
                .context(format!("running {} as {owner} through sudo", exe.display())))
        }
    }
}

/// `sudo -n -u OWNER EXE --namespace NS ARGS…` (sudo resets the environment, so the
/// namespace from `$VIWO_NAMESPACE` goes as the option).
fn sudo_command(owner: &str, exe: &Path, namespace: &str) -> std::process::Command {
    let mut c = std::process::Command::new("sudo");
    c.args(["-n", "-u", owner, "--"]).arg(exe);
    c.args(reexec_args(std::env::args_os().skip(1), namespace));
    c
}

/// The arguments for running again: `--namespace NS` first unless given already.
fn reexec_args(args: impl Iterator<Item = OsString>, namespace: &str) -> Vec<OsString> {
    let args: Vec<OsString> = args.collect();
    let given = args
        .iter()
        .any(|a| a == "--namespace" || a.to_string_lossy().starts_with("--namespace="));
    let mut out = Vec::with_capacity(args.len() + 2);
    if !given {
        out.push("--namespace".into());
        out.push(namespace.into());
    }
    out.extend(args);
    out
}

/// Root → `uid`: its supplementary groups, then `gid`, then the uid (this order: once
/// the uid is dropped the others cannot be changed any more).
fn become_user(uid: u32, gid: u32) -> Result<()> {
    let name = user_name(uid);
    let c = CString::new(name.clone()).context("user name")?;
    // SAFETY: `c` is a valid NUL-terminated string; initgroups/setgid/setuid have no
    // memory-safety preconditions. Called before any thread of this process starts.
    let failed = unsafe {
        libc::initgroups(c.as_ptr(), gid) != 0 || libc::setgid(gid) != 0 || libc::setuid(uid) != 0
    };
    if failed {
        return Err(io::Error::last_os_error()).with_context(|| {
            format!("switching from root to {name} (uid {uid}), the owner of the bus")
        });
    }
    Ok(())
}

/// The login name of `uid`, or the number when it has none.
fn user_name(uid: u32) -> String {
    let mut buf = vec![0u8; 4096];
    // SAFETY: an all-zero passwd is a valid value (null pointers, zero ids).
    let mut pw: libc::passwd = unsafe { std::mem::zeroed() };
    let mut found: *mut libc::passwd = std::ptr::null_mut();
    // SAFETY: every pointer is valid for the call; buf outlives the use of pw's fields.
    let rc =
        unsafe { libc::getpwuid_r(uid, &mut pw, buf.as_mut_ptr().cast(), buf.len(), &mut found) };
    if rc != 0 || found.is_null() || pw.pw_name.is_null() {
        return uid.to_string();
    }
    // SAFETY: getpwuid_r succeeded: pw_name points to a NUL-terminated string in buf.
    unsafe { std::ffi::CStr::from_ptr(pw.pw_name) }
        .to_string_lossy()
        .into_owned()
}

/// The name of group `gid`, or the number when it has none.
fn group_name(gid: u32) -> String {
    let mut buf = vec![0u8; 4096];
    // SAFETY: an all-zero group is a valid value (null pointers, zero id).
    let mut gr: libc::group = unsafe { std::mem::zeroed() };
    let mut found: *mut libc::group = std::ptr::null_mut();
    // SAFETY: every pointer is valid for the call; buf outlives the use of gr's fields.
    let rc =
        unsafe { libc::getgrgid_r(gid, &mut gr, buf.as_mut_ptr().cast(), buf.len(), &mut found) };
    if rc != 0 || found.is_null() || gr.gr_name.is_null() {
        return gid.to_string();
    }
    // SAFETY: getgrgid_r succeeded: gr_name points to a NUL-terminated string in buf.
    unsafe { std::ffi::CStr::from_ptr(gr.gr_name) }
        .to_string_lossy()
        .into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn denied() -> io::Result<(u32, u32)> {
        Err(io::Error::from(io::ErrorKind::PermissionDenied))
    }

    #[test]
    fn each_caller_gets_its_way_to_the_service_bus() {
        let svc = Path::new("/run/viwo/iceoryx2");
        // the owner, and anyone with their own directory
        assert_eq!(
            decide(None, svc, Ok((990, 990)), 990, "viwo"),
            BusAccess::Direct
        );
        assert_eq!(
            decide(
                Some("/tmp/mine".as_ref()),
                svc,
                Ok((990, 990)),
                1000,
                "alice"
            ),
            BusAccess::Direct
        );
        // no service on this machine
        let none = Err(io::Error::from(io::ErrorKind::NotFound));
        assert_eq!(decide(None, svc, none, 1000, "alice"), BusAccess::Direct);
        // root becomes the owner; a member goes through sudo
        assert_eq!(
            decide(None, svc, Ok((990, 991)), 0, "root"),
            BusAccess::BecomeOwner { uid: 990, gid: 991 }
        );
        assert_eq!(
            decide(None, svc, Ok((990, 990)), 1000, "alice"),
            BusAccess::Sudo { uid: 990 }
        );
        // an empty $VIWO_IPC_DIR is as if unset
        assert_eq!(
            decide(Some("".as_ref()), svc, Ok((990, 990)), 1000, "alice"),
            BusAccess::Sudo { uid: 990 }
        );
        // a non-member cannot enter /run/viwo: refused, naming the fix
        let BusAccess::Refused(why) = decide(None, svc, denied(), 1001, "mallory") else {
            panic!("a non-member must be refused");
        };
        assert!(
            why.contains("/run/viwo/iceoryx2") && why.contains("mallory"),
            "{why}"
        );
        assert!(why.contains("usermod -aG"), "{why}");
    }

    #[test]
    fn the_namespace_goes_along_unless_given() {
        let a = |v: &[&str]| v.iter().map(OsString::from).collect::<Vec<_>>();
        assert_eq!(
            reexec_args(a(&["hz", "imu"]).into_iter(), "viwo"),
            a(&["--namespace", "viwo", "hz", "imu"])
        );
        assert_eq!(
            reexec_args(a(&["--namespace=x", "hz", "imu"]).into_iter(), "viwo"),
            a(&["--namespace=x", "hz", "imu"])
        );
        assert_eq!(
            reexec_args(a(&["hz", "imu", "--namespace", "y"]).into_iter(), "viwo"),
            a(&["hz", "imu", "--namespace", "y"])
        );
    }

    #[test]
    fn names_of_ids_fall_back_to_the_number() {
        assert_eq!(user_name(0), "root");
        assert_eq!(group_name(0), "root");
        assert_eq!(user_name(4_000_000_000), "4000000000");
    }
}
