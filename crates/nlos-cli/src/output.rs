//! All-or-nothing output: files are written into a hidden staging folder beside their
//! destination and moved into place only when every one of them succeeded, so a failed
//! run leaves no partial output behind.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

pub struct Staging {
    dir: tempfile::TempDir,
    dest_dir: PathBuf,
    files: Vec<String>,
}

impl Staging {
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
pub fn write_text_atomic(path: &Path, text: &str) -> Result<()> {
    use std::io::Write;
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let mut tmp = tempfile::NamedTempFile::new_in(dir)
        .with_context(|| format!("cannot write {}", path.display()))?;
    tmp.write_all(text.as_bytes())?;
    // NamedTempFile is created 0600; a report is for everyone who can read the folder.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        tmp.as_file()
            .set_permissions(std::fs::Permissions::from_mode(0o644))?;
    }
    tmp.persist(path)
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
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
pub fn assemble(
    files: &[nlos_io::rows::RowsFile],
    dest_dir: &Path,
    stem: &str,
    ext: &str,
    record: serde_json::Value,
    memory_limit: u64,
    layout: nlos_io::h5stream::HLayout,
) -> Result<Vec<PathBuf>> {
    use nlos_render::driver::{stats_record, EXTRA_PER_TRANSIENT};
    nlos_io::assemble::check_complete(files, EXTRA_PER_TRANSIENT)?;
    let staging = Staging::new(dest_dir)?;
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
