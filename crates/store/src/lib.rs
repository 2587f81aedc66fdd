//! Durable files, for every crate that writes one: the atomic write and the content hash.
//!
//! - [`write_atomic`] / [`AtomicFile`]: a temporary file in the destination's folder,
//!   flushed to disk, then renamed over the destination. A reader sees the old file or the
//!   new one, never half of one. A destination that exists and is not a regular file (a
//!   FIFO, a device, a folder) is refused, never replaced; a symbolic link is written
//!   through: its final target is what gets replaced.
//! - [`read`] / [`read_to_string`] / [`open_regular`]: the reads of files found inside a
//!   dataset or run folder, which refuse anything but a regular file: a FIFO in place of a
//!   shard would block forever, a device never end. (Files a user names on the command
//!   line, such as a `--config`, may be pipes: `--config <(uwdt config)` works.)
//! - [`fnv1a64`] / [`Fnv1a`]: 64-bit FNV-1a, the checksum of dataset shards, of stage
//!   settings and of replay fingerprints; [`canonical_json`], the text a seal hashes.
//! - [`from_json`]: the JSON reader of uwdt's own files, whose type errors name the field;
//!   [`differing_fields`]: what a refusal to resume with other settings names.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// A failed write, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{} is in use by another uwdt ({holder}); wait for it to finish, or use another folder", path.display())]
    Busy { path: PathBuf, holder: String },
    /// The OS error is the `source`, so a printed chain shows it once.
    #[error("{}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{} is a {kind}, not a regular file: refusing to replace it", path.display())]
    NotRegular { path: PathBuf, kind: &'static str },
}

impl StoreError {
    /// The whole message in one string, the OS error included (for callers that keep
    /// only a message, not the error chain).
    pub fn full_message(&self) -> String {
        match self {
            StoreError::Io { path, source } => format!("{}: {source}", path.display()),
            e => e.to_string(),
        }
    }

    /// The file the error is about.
    pub fn path(&self) -> &Path {
        match self {
            StoreError::Io { path, .. }
            | StoreError::NotRegular { path, .. }
            | StoreError::Busy { path, .. } => path,
        }
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> StoreError + '_ {
    move |source| StoreError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// What `path` names, for the refusal message; `None` for a regular file or nothing.
fn non_regular_kind(meta: &std::fs::Metadata) -> Option<&'static str> {
    let t = meta.file_type();
    if t.is_file() {
        return None;
    }
    if t.is_dir() {
        return Some("folder");
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return Some("FIFO");
        }
        if t.is_socket() {
            return Some("socket");
        }
        if t.is_block_device() || t.is_char_device() {
            return Some("device");
        }
    }
    Some("special file")
}

/// An error unless `path` (links followed) is a regular file.
fn check_regular(path: &Path) -> std::io::Result<()> {
    match non_regular_kind(&std::fs::metadata(path)?) {
        None => Ok(()),
        Some(kind) => Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("a {kind}, not a regular file: refusing to read it (a FIFO would block, a device never end)"),
        )),
    }
}

/// An error unless `path` is absent or (links followed) a regular file: checked before a
/// file is opened for appending, which on a FIFO would block.
pub fn regular_or_absent(path: &Path) -> std::io::Result<()> {
    match std::fs::metadata(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e),
        Ok(m) => match non_regular_kind(&m) {
            None => Ok(()),
            Some(kind) => Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!("a {kind}, not a regular file: refusing to write into it"),
            )),
        },
    }
}

/// Opens `path` for reading once it is known to be a regular file.
pub fn open_regular(path: &Path) -> std::io::Result<std::fs::File> {
    check_regular(path)?;
    std::fs::File::open(path)
}

/// `std::fs::read` of a regular file only.
pub fn read(path: &Path) -> std::io::Result<Vec<u8>> {
    check_regular(path)?;
    std::fs::read(path)
}

/// `std::fs::read_to_string` of a regular file only.
pub fn read_to_string(path: &Path) -> std::io::Result<String> {
    check_regular(path)?;
    std::fs::read_to_string(path)
}

/// The file a write to `path` replaces: `path` itself, or the final target of a symbolic
/// link. Errors if that exists and is not a regular file.
pub fn destination(path: &Path) -> Result<PathBuf, StoreError> {
    let mut dest = path.to_path_buf();
    // a chain of links, resolved one by one so a dangling link's target can be created
    for _ in 0..40 {
        match std::fs::symlink_metadata(&dest) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(dest),
            Err(e) => return Err(io(&dest)(e)),
            Ok(m) if m.file_type().is_symlink() => {
                let target = std::fs::read_link(&dest).map_err(io(&dest))?;
                dest = match dest.parent() {
                    Some(dir) if target.is_relative() => dir.join(target),
                    _ => target,
                };
            }
            Ok(m) => {
                return match non_regular_kind(&m) {
                    None => Ok(dest),
                    Some(kind) => Err(StoreError::NotRegular { path: dest, kind }),
                }
            }
        }
    }
    Err(io(path)(std::io::Error::other(
        "too many levels of symbolic links",
    )))
}

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// Whether `path` is one of [`AtomicFile`]'s temporaries (`.uwdt-PID-N.tmp`), which an
/// interrupted writer may leave behind and only those may be cleaned up.
pub fn is_temporary(path: &Path) -> bool {
    let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
        return false;
    };
    let Some(mid) = name
        .strip_prefix(".uwdt-")
        .and_then(|n| n.strip_suffix(".tmp"))
    else {
        return false;
    };
    let mut parts = mid.split('-');
    let digits =
        |p: Option<&str>| p.is_some_and(|p| !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit()));
    digits(parts.next()) && digits(parts.next()) && parts.next().is_none()
}

/// A file being written, that replaces its destination only on [`AtomicFile::commit`];
/// dropped uncommitted, it leaves the destination untouched and removes its temporary.
pub struct AtomicFile {
    dest: PathBuf,
    tmp: PathBuf,
    file: Option<std::fs::File>,
}

impl AtomicFile {
    /// Starts writing `path` (checked as [`destination`] says). The temporary file is
    /// hidden, short-named (so any legal destination name works) and unique per process
    /// and call: `.uwdt-PID-N.tmp` in the destination's folder.
    pub fn create(path: &Path) -> Result<Self, StoreError> {
        let dest = destination(path)?;
        let dir = match dest.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let tmp = dir.join(format!(".uwdt-{}-{n}.tmp", std::process::id()));
        // an error names the destination, never the hidden temporary (a user never asked
        // for that file)
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)
            .map_err(io(&dest))?;
        Ok(Self {
            dest,
            tmp,
            file: Some(file),
        })
    }

    /// The temporary file's path (for writers that want a path, not a handle).
    pub fn temp_path(&self) -> &Path {
        &self.tmp
    }

    /// The open temporary file.
    pub fn file(&mut self) -> &mut std::fs::File {
        self.file.as_mut().expect("open until commit")
    }

    /// Flushes the temporary file to disk and renames it over the destination (re-checked:
    /// it must still not be a non-regular file).
    pub fn commit(mut self) -> Result<(), StoreError> {
        let f = self.file.take().expect("open until commit");
        // the file may have been written through `temp_path`: sync what is on disk
        drop(f);
        let f = std::fs::OpenOptions::new()
            .write(true)
            .open(&self.tmp)
            .map_err(io(&self.tmp))?;
        f.sync_all().map_err(io(&self.tmp))?;
        drop(f);
        let dest = destination(&self.dest)?;
        std::fs::rename(&self.tmp, &dest).map_err(io(&dest))?;
        // the rename itself is durable once the folder is synced (best effort: not every
        // file system lets a folder be opened for syncing)
        if let Some(dir) = dest.parent().filter(|d| !d.as_os_str().is_empty()) {
            if let Ok(d) = std::fs::File::open(dir) {
                let _ = d.sync_all();
            }
        }
        Ok(())
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if self.file.is_some() || self.tmp.exists() {
            self.file = None;
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Writes `bytes` to `path` atomically (see [`AtomicFile`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
    let mut f = AtomicFile::create(path)?;
    let tmp = f.temp_path().to_path_buf();
    f.file().write_all(bytes).map_err(io(&tmp))?;
    f.commit()
}

/// An advisory lock on a folder that one writer owns (a dataset, a run): held while the
/// value lives, released when it is dropped or the process ends (also by a kill).
#[derive(Debug)]
pub struct FolderLock {
    _file: std::fs::File,
}

/// The lock file inside a locked folder.
pub const LOCK_FILE: &str = ".uwdt.lock";

/// Takes `dir`'s lock (the folder must exist), naming this process as the holder; if
/// another process holds it, fails at once with [`StoreError::Busy`] naming that holder.
pub fn lock_folder(dir: &Path, what: &str) -> Result<FolderLock, StoreError> {
    let path = dir.join(LOCK_FILE);
    regular_or_absent(&path).map_err(io(&path))?;
    let mut file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(io(&path))?;
    match file.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            let holder = std::fs::read_to_string(&path).unwrap_or_default();
            let holder = holder.trim();
            return Err(StoreError::Busy {
                path: dir.to_path_buf(),
                holder: if holder.is_empty() {
                    "a process that has not named itself yet".into()
                } else {
                    holder.into()
                },
            });
        }
        Err(std::fs::TryLockError::Error(e)) => return Err(io(&path)(e)),
    }
    file.set_len(0).map_err(io(&path))?;
    writeln!(file, "process {} ({what})", std::process::id()).map_err(io(&path))?;
    Ok(FolderLock { _file: file })
}

/// Streaming 64-bit FNV-1a.
#[derive(Clone, Copy, Debug)]
pub struct Fnv1a(u64);

impl Default for Fnv1a {
    fn default() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv1a {
    pub fn write(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.0 = (self.0 ^ *b as u64).wrapping_mul(0x0000_0100_0000_01b3);
        }
    }

    pub fn write_u64(&mut self, x: u64) {
        self.write(&x.to_le_bytes());
    }

    pub fn finish(&self) -> u64 {
        self.0
    }
}

/// 64-bit FNV-1a of `bytes`.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h = Fnv1a::default();
    h.write(bytes);
    h.finish()
}

/// `v` as compact JSON text with every object's keys sorted: the same bytes whatever
/// order a writer put them in, for hashing what was parsed back.
pub fn canonical_json(v: &serde_json::Value) -> String {
    fn walk(v: &serde_json::Value, out: &mut String) {
        use serde_json::Value;
        match v {
            Value::Object(m) => {
                let mut keys: Vec<&String> = m.keys().collect();
                keys.sort();
                out.push('{');
                for (i, k) in keys.into_iter().enumerate() {
                    if i > 0 {
                        out.push(',');
                    }
                    out.push_str(&Value::String(k.clone()).to_string());
                    out.push(':');
                    walk(&m[k], out);
                }
                out.push('}');
            }
            Value::Array(a) => {
                out.push('[');
                for (i, x) in a.iter().enumerate() {
                    if i > 0 {
                        out.push(',');
                    }
                    walk(x, out);
                }
                out.push(']');
            }
            other => out.push_str(&other.to_string()),
        }
    }
    let mut out = String::new();
    walk(v, &mut out);
    out
}

/// Parses JSON text into `T`; a type error names the field it is in (`field `a.b[2]`:
/// ...`), a syntax error its line and column.
pub fn from_json<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, String> {
    let mut de = serde_json::Deserializer::from_str(text);
    let v = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        if path == "." || inner.is_syntax() || inner.is_eof() {
            inner.to_string()
        } else {
            format!("field `{path}`: {inner}")
        }
    })?;
    de.end().map_err(|e| e.to_string())?;
    Ok(v)
}

/// The fields in which two JSON documents differ, as `path: saved → now` with dotted paths
/// into objects (at most five): what a refusal to resume or reuse names.
pub fn differing_fields(saved: &serde_json::Value, now: &serde_json::Value) -> Vec<String> {
    use serde_json::Value;
    fn walk(at: &str, a: &Value, b: &Value, out: &mut Vec<String>) {
        match (a, b) {
            (Value::Object(x), Value::Object(y)) => {
                let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
                keys.sort();
                keys.dedup();
                for k in keys {
                    let p = if at.is_empty() {
                        k.clone()
                    } else {
                        format!("{at}.{k}")
                    };
                    walk(
                        &p,
                        x.get(k).unwrap_or(&Value::Null),
                        y.get(k).unwrap_or(&Value::Null),
                        out,
                    );
                }
            }
            _ if a != b => out.push(format!("{at}: {a} → {b}")),
            _ => {}
        }
    }
    let mut out = Vec::new();
    walk("", saved, now, &mut out);
    out.truncate(5);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_json_type_error_names_its_field() {
        #[derive(serde::Deserialize, Debug)]
        #[allow(dead_code)]
        struct Inner {
            h: f64,
        }
        #[derive(serde::Deserialize, Debug)]
        #[allow(dead_code)]
        struct Outer {
            a: Vec<Inner>,
        }
        let e = from_json::<Outer>(r#"{"a": [{"h": 1}, {"h": "x"}]}"#).unwrap_err();
        assert!(e.starts_with("field `a[1].h`: invalid type"), "{e}");
        let e = from_json::<Outer>(r#"{"a": ["#).unwrap_err();
        assert!(e.contains("line 1"), "{e}");
        assert!(from_json::<Outer>(r#"{"a": []} x"#).is_err());
        assert!(from_json::<Outer>(r#"{"a": [{"h": 2}]}"#).is_ok());
    }

    #[test]
    fn a_refusal_names_the_fields_that_differ() {
        let a =
            serde_json::json!({"sac": {"reward": "normalized", "seed": 0}, "net": {"hidden": 256}});
        let b = serde_json::json!({"sac": {"reward": "raw", "seed": 0}, "net": {"hidden": 256}});
        assert_eq!(
            differing_fields(&a, &b),
            vec!["sac.reward: \"normalized\" → \"raw\"".to_string()]
        );
        assert!(differing_fields(&a, &a).is_empty());
    }

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("uwdt-store-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn fnv1a_matches_the_published_vectors() {
        // the FNV reference test vectors for 64-bit FNV-1a
        assert_eq!(fnv1a64(b""), 0xcbf29ce484222325);
        assert_eq!(fnv1a64(b"a"), 0xaf63dc4c8601ec8c);
        assert_eq!(fnv1a64(b"foobar"), 0x85944171f73967e8);
        let mut h = Fnv1a::default();
        h.write(b"foo");
        h.write(b"bar");
        assert_eq!(h.finish(), fnv1a64(b"foobar"));
    }

    #[test]
    fn a_write_replaces_a_regular_file_and_leaves_no_temporary() {
        let d = scratch("regular");
        let p = d.join("out.json");
        std::fs::write(&p, "old").unwrap();
        write_atomic(&p, b"new").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"new");
        let names: Vec<_> = std::fs::read_dir(&d).unwrap().collect();
        assert_eq!(names.len(), 1, "only the destination remains");
    }

    #[test]
    fn a_locked_folder_names_its_holder_and_frees_on_drop() {
        let d = scratch("lock");
        let first = lock_folder(&d, "generate").unwrap();
        // a second open file description conflicts even within one process
        let e = lock_folder(&d, "train").unwrap_err();
        assert!(matches!(&e, StoreError::Busy { .. }), "{e}");
        let msg = e.to_string();
        assert!(
            msg.contains("generate") && msg.contains(&std::process::id().to_string()),
            "{msg}"
        );
        drop(first);
        let _again = lock_folder(&d, "train").unwrap();
    }

    #[test]
    fn only_our_temporaries_count_as_temporary() {
        assert!(is_temporary(Path::new("d/.uwdt-12-0.tmp")));
        assert!(!is_temporary(Path::new("d/notes.tmp")));
        assert!(!is_temporary(Path::new("d/.uwdt-12.tmp")));
        assert!(!is_temporary(Path::new("d/.uwdt-x-1.tmp")));
    }

    #[test]
    fn a_long_legal_name_is_written() {
        let d = scratch("long");
        let p = d.join("x".repeat(250));
        write_atomic(&p, b"ok").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"ok");
    }

    #[test]
    fn an_uncommitted_file_changes_nothing() {
        let d = scratch("drop");
        let p = d.join("out");
        std::fs::write(&p, "old").unwrap();
        {
            let mut f = AtomicFile::create(&p).unwrap();
            f.file().write_all(b"half").unwrap();
        }
        assert_eq!(std::fs::read(&p).unwrap(), b"old");
        assert_eq!(std::fs::read_dir(&d).unwrap().count(), 1);
    }

    #[test]
    fn a_folder_is_refused() {
        let d = scratch("folder");
        let p = d.join("sub");
        std::fs::create_dir(&p).unwrap();
        let e = write_atomic(&p, b"x").unwrap_err();
        assert!(
            matches!(e, StoreError::NotRegular { kind: "folder", .. }),
            "{e}"
        );
        assert!(p.is_dir());
    }

    #[cfg(unix)]
    #[test]
    fn a_symlink_is_written_through_and_a_device_refused() {
        let d = scratch("link");
        let target = d.join("target.txt");
        std::fs::write(&target, "old").unwrap();
        let link = d.join("link.txt");
        std::os::unix::fs::symlink("target.txt", &link).unwrap();
        write_atomic(&link, b"new").unwrap();
        assert!(std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink());
        assert_eq!(std::fs::read(&target).unwrap(), b"new");
        // a dangling link: its target is created
        let dangling = d.join("dangling");
        std::os::unix::fs::symlink("made.txt", &dangling).unwrap();
        write_atomic(&dangling, b"made").unwrap();
        assert_eq!(std::fs::read(d.join("made.txt")).unwrap(), b"made");
        // /dev/null is a character device: refused, untouched
        let e = write_atomic(Path::new("/dev/null"), b"x").unwrap_err();
        assert!(
            matches!(e, StoreError::NotRegular { kind: "device", .. }),
            "{e}"
        );
        // a FIFO (made by the system's mkfifo, where there is one): refused, no hang
        let fifo = d.join("fifo");
        if std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .is_ok_and(|s| s.success())
        {
            let e = write_atomic(&fifo, b"x").unwrap_err();
            assert!(
                matches!(e, StoreError::NotRegular { kind: "FIFO", .. }),
                "{e}"
            );
        }
        let link_to_dev = d.join("null");
        std::os::unix::fs::symlink("/dev/null", &link_to_dev).unwrap();
        assert!(write_atomic(&link_to_dev, b"x").is_err());
    }

    #[test]
    fn canonical_json_ignores_key_order_and_nothing_else() {
        let a: serde_json::Value =
            serde_json::from_str(r#"{"b":[1,{"y":2,"x":"é"}],"a":0.1}"#).unwrap();
        let b: serde_json::Value =
            serde_json::from_str(r#"{"a":0.1,"b":[1,{"x":"é","y":2}]}"#).unwrap();
        assert_eq!(canonical_json(&a), r#"{"a":0.1,"b":[1,{"x":"é","y":2}]}"#);
        assert_eq!(canonical_json(&a), canonical_json(&b));
        let c: serde_json::Value =
            serde_json::from_str(r#"{"a":0.1,"b":[{"x":"é","y":2},1]}"#).unwrap();
        assert_ne!(canonical_json(&a), canonical_json(&c));
    }
}
