//! All-or-nothing output: files are written into a hidden staging folder beside their
//! destination and moved into place only when every one of them succeeded, so a failed
//! run leaves no partial output behind. No output ever replaces an input: every
//! subcommand lists the files it reads ([`Inputs`]) and refuses, before any work, an
//! output that is one of them (by file identity, so another spelling of the path, a
//! symbolic or a hard link is caught too); [`Staging::commit`] checks again before it
//! moves anything into place.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// The identity of an existing file: (device, inode) on Unix, the canonical path
/// elsewhere.
#[derive(Debug, Clone, PartialEq, Eq)]
enum FileId {
    #[cfg(unix)]
    Inode(u64, u64),
    #[cfg(not(unix))]
    Path(PathBuf),
}

fn file_id(path: &Path) -> Option<FileId> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        let m = std::fs::metadata(path).ok()?;
        Some(FileId::Inode(m.dev(), m.ino()))
    }
    #[cfg(not(unix))]
    {
        std::fs::canonicalize(path).ok().map(FileId::Path)
    }
}

/// The files a run reads, by role ("scene", "capture", ...), to refuse outputs that
/// would replace one of them.
#[derive(Debug, Clone, Default)]
pub struct Inputs {
    files: Vec<(String, PathBuf, FileId)>,
}

impl Inputs {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds `path` (ignored when it does not exist: it cannot be replaced then).
    pub fn add(&mut self, role: &str, path: &Path) -> &mut Self {
        if let Some(id) = file_id(path) {
            self.files.push((role.to_string(), path.to_path_buf(), id));
        }
        self
    }

    /// Adds `path` when given.
    pub fn add_opt(&mut self, role: &str, path: Option<&Path>) -> &mut Self {
        if let Some(p) = path {
            self.add(role, p);
        }
        self
    }

    /// An error when writing `output` would replace one of the inputs.
    pub fn check(&self, output: &Path) -> Result<()> {
        let Some(id) = file_id(output) else {
            return Ok(());
        };
        if let Some((role, p, _)) = self.files.iter().find(|(_, _, i)| *i == id) {
            anyhow::bail!(
                "output {} is the {role} {} this run reads: refusing to replace an input; \
                 choose another output name",
                output.display(),
                p.display()
            );
        }
        Ok(())
    }

    /// [`Inputs::check`] of every path.
    pub fn check_all<P: AsRef<Path>>(&self, outputs: impl IntoIterator<Item = P>) -> Result<()> {
        outputs.into_iter().try_for_each(|p| self.check(p.as_ref()))
    }
}

pub struct Staging {
    dir: tempfile::TempDir,
    dest_dir: PathBuf,
    files: Vec<String>,
    inputs: Inputs,
}

impl Staging {
    /// A staging folder in `dest_dir` whose files may not replace any of `inputs`.
    pub fn guarded(dest_dir: &Path, inputs: &Inputs) -> Result<Self> {
        let mut st = Self::new(dest_dir)?;
        st.inputs = inputs.clone();
        Ok(st)
    }

    pub fn new(dest_dir: &Path) -> Result<Self> {
        std::fs::create_dir_all(dest_dir)
            .with_context(|| format!("cannot create output folder {}", dest_dir.display()))?;
        let dir = tempfile::Builder::new()
            .prefix(".nlos-staging-")
            .tempdir_in(dest_dir)
            .with_context(|| format!("cannot create a staging folder in {}", dest_dir.display()))?;
        Ok(Self {
            dir,
            dest_dir: dest_dir.to_path_buf(),
            files: Vec::new(),
            inputs: Inputs::new(),
        })
    }

    /// Path inside the staging folder for the final file name `name`.
    pub fn path(&mut self, name: &str) -> PathBuf {
        self.files.push(name.to_string());
        self.dir.path().join(name)
    }

    pub fn dir(&self) -> &Path {
        self.dir.path()
    }

    /// Moves every staged file into place; returns the final paths.
    pub fn commit(self) -> Result<Vec<PathBuf>> {
        let mut out = Vec::new();
        let mut names: Vec<String> = std::fs::read_dir(self.dir.path())?
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        for name in &names {
            self.inputs.check(&self.dest_dir.join(name))?;
        }
        for name in names {
            let to = self.dest_dir.join(&name);
            std::fs::rename(self.dir.path().join(&name), &to)
                .with_context(|| format!("cannot move output into place at {}", to.display()))?;
            out.push(to);
        }
        let _ = &self.files;
        Ok(out)
    }
}

/// Writes `text` atomically to `path` (temporary file in the same folder, then rename).
/// Call [`Inputs::check`] first where `path` could be an input.
pub fn write_text_atomic(path: &Path, text: &str) -> Result<()> {
    Ok(nlos_io::write_text_atomic(path, text)?)
}

/// An HDF5 output path split into (folder, stem, extension), refusing other extensions.
pub fn h5_output(path: &Path) -> Result<(PathBuf, String, String)> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    if !matches!(ext, "h5" | "hdf5") {
        anyhow::bail!(
            "output {}: expected a .h5 or .hdf5 file name",
            path.display()
        );
    }
    let stem = path
        .file_stem()
        .and_then(|s| s.to_str())
        .context("output file name has no stem")?
        .to_string();
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
        .to_path_buf();
    Ok((dir, stem, ext.to_string()))
}

/// The final outputs of complete row files (`nlos_io::assemble`), staged and moved into
/// place together beside `dest_dir/stem.ext`; the record's `stats` add up the render's
/// per-transient counters (`nlos_render::driver`). Shared by `nlos render` and
/// `nlos merge`, so a merged sharded render writes exactly what one render writes.
#[allow(clippy::too_many_arguments)]
pub fn assemble(
    files: &[nlos_io::rows::RowsFile],
    dest_dir: &Path,
    stem: &str,
    ext: &str,
    record: serde_json::Value,
    memory_limit: u64,
    layout: nlos_io::h5stream::HLayout,
    inputs: &Inputs,
) -> Result<Vec<PathBuf>> {
    use nlos_render::driver::{stats_record, EXTRA_PER_TRANSIENT};
    nlos_io::assemble::check_complete(files, EXTRA_PER_TRANSIENT)?;
    let staging = Staging::guarded(dest_dir, inputs)?;
    let out = nlos_io::assemble::FinalOutputs {
        dir: staging.dir(),
        stem,
        ext,
        memory_limit,
        layout,
        extra_per_transient: EXTRA_PER_TRANSIENT,
    };
    nlos_io::assemble::write_final(files, &out, record, stats_record)?;
    staging.commit()
}

/// The files the final step of a render of `stem.ext` into `dir` writes (every output
/// capture with `tags` as sidecars, the previews, the JSON record).
pub fn render_outputs(dir: &Path, stem: &str, ext: &str, tags: &[&str]) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = tags
        .iter()
        .map(|t| {
            if t.is_empty() {
                dir.join(format!("{stem}.{ext}"))
            } else {
                dir.join(format!("{stem}.{t}.{ext}"))
            }
        })
        .collect();
    for f in ["_steady.png", "_steady.exr", "_xt.png", ".json"] {
        v.push(dir.join(format!("{stem}{f}")));
    }
    v
}

/// Refuses to replace `stem.json` beside a render's output unless it is a run record
/// of an earlier render (an object with `nlos_version`): a scene, spec or any other JSON
/// the user keeps there is never overwritten by the record.
pub fn check_record_slot(path: &Path) -> Result<()> {
    if !path.exists() {
        return Ok(());
    }
    let is_record = nlos_io::check_input(path, "run record", false).is_ok()
        && std::fs::read_to_string(path)
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .is_some_and(|v| v.get("nlos_version").is_some());
    if !is_record {
        anyhow::bail!(
            "{} exists and is not the run record of an earlier render: the run record \
             would replace it; choose another output name (or move that file)",
            path.display()
        );
    }
    Ok(())
}

/// Reads a whole text input (calibration, voltages, galvo model, specs) within the
/// text limit of `nlos_core::limits`, refusing devices, pipes and folders.
pub fn read_text_input(path: &Path, what: &str) -> Result<String> {
    let cannot = || format!("cannot read {what} {}", path.display());
    match nlos_io::check_input(path, what, false) {
        Err(nlos_io::IoError::Io { source, .. }) => return Err(source).with_context(cannot),
        Err(e) => return Err(e.into()),
        Ok(_) => {}
    }
    std::fs::read_to_string(path).with_context(cannot)
}
