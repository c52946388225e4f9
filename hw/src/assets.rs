//! Where torl finds its scene files at run time, and the copies built into the binary.
//!
//! An installed `torl` must not depend on the source tree it was built from, so no run-time path
//! comes from `CARGO_MANIFEST_DIR`. A scene file (`latch_box.toml`, `piper.urdf`, ...) is looked
//! for, in order:
//!
//! 1. in each directory of the `TORL_SCENES` environment variable (a `PATH`-style list), when it
//!    is set: then only there, and not finding it is an error naming every place looked;
//! 2. otherwise in `./scenes/` (the working directory's, e.g. a checkout's root),
//!    `<exe dir>/../share/torl/scenes/` (an installed prefix) and `<exe dir>/scenes/` (an unpacked
//!    archive), and finally in the binary itself: the workspace's `scenes/latch_box.toml` and
//!    `scenes/piper.urdf` are compiled in ([`BUILTIN_FILES`]).
//!
//! A built-in file goes by the path `<built-in>/NAME` ([`builtin_path`]), which
//! [`read_to_string`] resolves without touching the file system, so a scene loaded from the
//! built-in copy finds its URDF (`piper.urdf`, relative to the scene) there too, and a run's
//! `config.json` says which copy it used. A command's `--scene FILE` bypasses the search.

use std::borrow::Cow;
use std::ffi::OsStr;
use std::path::{Path, PathBuf};

/// The environment variable naming the scene directories (a `PATH`-style list).
pub const SCENES_ENV: &str = "TORL_SCENES";

/// The directory name built-in files go by; it names no directory on disk.
pub const BUILTIN_DIR: &str = "<built-in>";

/// The files built into the binary, by name: the workspace's `scenes/` at build time.
pub const BUILTIN_FILES: [(&str, &str); 2] = [
    (
        "latch_box.toml",
        include_str!("../../scenes/latch_box.toml"),
    ),
    ("piper.urdf", include_str!("../../scenes/piper.urdf")),
];

/// A scene file that was looked for and not found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("cannot find `{name}`: looked for {}{}", list(.looked), hint(.from_env, .name))]
pub struct NotFound {
    /// The file name looked for.
    pub name: String,
    /// Every path tried, in order.
    pub looked: Vec<PathBuf>,
    /// Whether the places came from `TORL_SCENES` (then the built-in copy is not used).
    pub from_env: bool,
}

fn list(paths: &[PathBuf]) -> String {
    if paths.is_empty() {
        return "it nowhere (no directory to search)".into();
    }
    paths
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

fn hint(from_env: &bool, name: &str) -> String {
    match (from_env, builtin_text_by_name(name).is_some()) {
        (true, true) => format!(
            " (the directories in {SCENES_ENV}; unset it to use the built-in copy, or pass the \
             file itself)"
        ),
        (true, false) => format!(" (the directories in {SCENES_ENV})"),
        (false, _) => {
            format!("; set {SCENES_ENV} to the directory holding it, or pass the file itself")
        }
    }
}

/// The directories searched, in order, and whether they came from `TORL_SCENES`.
#[derive(Debug, Clone, PartialEq)]
pub struct SearchPath {
    /// The directories, in order.
    pub dirs: Vec<PathBuf>,
    /// Whether `TORL_SCENES` named them (then it alone counts).
    pub from_env: bool,
}

impl SearchPath {
    /// The search path for a given `TORL_SCENES` value, working directory and executable path
    /// (pure, for tests): see the module docs for the order.
    pub fn new(env: Option<&OsStr>, cwd: Option<&Path>, exe: Option<&Path>) -> SearchPath {
        if let Some(v) = env.filter(|v| !v.is_empty()) {
            return SearchPath {
                dirs: std::env::split_paths(v).collect(),
                from_env: true,
            };
        }
        let mut dirs = Vec::new();
        dirs.push(cwd.map_or_else(|| PathBuf::from("scenes"), |d| d.join("scenes")));
        if let Some(dir) = exe.and_then(Path::parent) {
            dirs.push(dir.join("..").join("share").join("torl").join("scenes"));
            dirs.push(dir.join("scenes"));
        }
        SearchPath {
            dirs,
            from_env: false,
        }
    }

    /// This process's search path: its `TORL_SCENES`, working directory and executable.
    pub fn of_process() -> SearchPath {
        let env = std::env::var_os(SCENES_ENV);
        let cwd = std::env::current_dir().ok();
        let exe = std::env::current_exe().ok();
        SearchPath::new(env.as_deref(), cwd.as_deref(), exe.as_deref())
    }

    /// The first `dir/name` for which `exists` holds; else the built-in copy unless the
    /// directories came from `TORL_SCENES`; else an error naming every path tried.
    pub fn find_with(
        &self,
        name: &str,
        exists: impl Fn(&Path) -> bool,
    ) -> Result<PathBuf, NotFound> {
        let looked: Vec<PathBuf> = self.dirs.iter().map(|d| d.join(name)).collect();
        if let Some(p) = looked.iter().find(|p| exists(p)) {
            return Ok(p.clone());
        }
        if !self.from_env && builtin_text_by_name(name).is_some() {
            return Ok(builtin_path(name));
        }
        Err(NotFound {
            name: name.to_owned(),
            looked,
            from_env: self.from_env,
        })
    }
}

/// Finds the scene file `name` for this process (see the module docs).
pub fn find(name: &str) -> Result<PathBuf, NotFound> {
    SearchPath::of_process().find_with(name, Path::is_file)
}

/// The path the built-in file `name` goes by: `<built-in>/NAME`.
pub fn builtin_path(name: &str) -> PathBuf {
    Path::new(BUILTIN_DIR).join(name)
}

fn builtin_text_by_name(name: &str) -> Option<&'static str> {
    BUILTIN_FILES
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, text)| *text)
}

/// The text of the built-in file `path` names (`<built-in>/NAME`), if it names one.
pub fn builtin_text(path: &Path) -> Option<&'static str> {
    if path.parent() != Some(Path::new(BUILTIN_DIR)) {
        return None;
    }
    builtin_text_by_name(path.file_name()?.to_str()?)
}

/// Reads a text file, or the built-in copy a `<built-in>/NAME` path names.
pub fn read_to_string(path: &Path) -> std::io::Result<Cow<'static, str>> {
    match builtin_text(path) {
        Some(text) => Ok(Cow::Borrowed(text)),
        None => std::fs::read_to_string(path).map(Cow::Owned),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    fn exists_in(files: &'static [&'static str]) -> impl Fn(&Path) -> bool {
        move |p: &Path| files.iter().any(|f| Path::new(f) == p)
    }

    #[test]
    fn the_working_directory_comes_first_then_the_executable_then_the_built_in_copy() {
        let sp = SearchPath::new(
            None,
            Some(Path::new("/work")),
            Some(Path::new("/opt/torl/bin/torl")),
        );
        assert_eq!(
            sp.dirs,
            [
                PathBuf::from("/work/scenes"),
                PathBuf::from("/opt/torl/bin/../share/torl/scenes"),
                PathBuf::from("/opt/torl/bin/scenes"),
            ]
        );
        let both = exists_in(&[
            "/opt/torl/bin/../share/torl/scenes/piper.urdf",
            "/opt/torl/bin/scenes/piper.urdf",
        ]);
        assert_eq!(
            sp.find_with("piper.urdf", both).unwrap(),
            PathBuf::from("/opt/torl/bin/../share/torl/scenes/piper.urdf")
        );
        let found = sp.find_with("latch_box.toml", |_| false).unwrap();
        assert_eq!(found, PathBuf::from("<built-in>/latch_box.toml"));
        assert!(read_to_string(&found).unwrap().contains("[safety]"));
    }

    #[test]
    fn torl_scenes_alone_counts_and_a_miss_names_every_place_looked() {
        let sp = SearchPath::new(Some(OsStr::new("/a:/b")), Some(Path::new("/work")), None);
        assert!(sp.from_env);
        let err = sp.find_with("latch_box.toml", |_| false).unwrap_err();
        assert_eq!(
            err.looked,
            [
                PathBuf::from("/a/latch_box.toml"),
                PathBuf::from("/b/latch_box.toml")
            ]
        );
        let msg = err.to_string();
        assert!(
            msg.contains("/a/latch_box.toml, /b/latch_box.toml") && msg.contains("TORL_SCENES"),
            "{msg}"
        );
        let found = sp
            .find_with("latch_box.toml", exists_in(&["/b/latch_box.toml"]))
            .unwrap();
        assert_eq!(found, PathBuf::from("/b/latch_box.toml"));
    }

    #[test]
    fn a_file_with_no_built_in_copy_is_an_error_naming_every_place_looked() {
        let sp = SearchPath::new(None, Some(Path::new("/work")), Some(Path::new("/x/torl")));
        let err = sp.find_with("other.toml", |_| false).unwrap_err();
        assert_eq!(err.looked.len(), 3);
        let msg = err.to_string();
        assert!(
            msg.contains("/work/scenes/other.toml") && msg.contains("/x/scenes/other.toml"),
            "{msg}"
        );
    }

    #[test]
    fn built_in_paths_resolve_without_the_file_system() {
        assert!(builtin_text(Path::new("<built-in>/piper.urdf")).is_some());
        assert!(builtin_text(Path::new("piper.urdf")).is_none());
        assert!(builtin_text(Path::new("/x/<built-in>/piper.urdf")).is_none());
        let missing = read_to_string(Path::new("<built-in>/nope.toml")).unwrap_err();
        assert_eq!(missing.kind(), std::io::ErrorKind::NotFound);
        // The URDF uses no meshes, so the built-in copy needs no other file.
        let (_, urdf) = BUILTIN_FILES[1];
        assert!(!urdf.contains("<mesh"));
    }
}
