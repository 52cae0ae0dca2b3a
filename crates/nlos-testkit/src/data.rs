//! Where the real recordings live. Every test and tool that reads `../shared/data`
//! finds it through [`shared_data_dir`], so there is one place to change.

use std::path::PathBuf;

/// The folder of real SPAD recordings: `$NLOS_DATA` if set, else `../shared/data`
/// beside the workspace root. `None` (with the reason) when it is absent, e.g. in a
/// user's fresh clone.
pub fn shared_data_dir() -> Result<PathBuf, String> {
    let dir = match std::env::var_os("NLOS_DATA") {
        Some(d) => PathBuf::from(d),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"),
    };
    if dir.is_dir() {
        Ok(dir)
    } else {
        Err(format!(
            "real-data folder {} not found (set NLOS_DATA to the shared/data folder; a fresh clone has none)",
            dir.display()
        ))
    }
}

/// For tests: the path of a file under the data folder, or `None` after printing why the
/// test is skipped. In CI (`CI` set) a missing folder is an error, not a skip.
pub fn shared_data_file(rel: &str) -> Option<PathBuf> {
    match shared_data_dir() {
        Ok(d) => {
            let p = d.join(rel);
            assert!(
                p.is_file(),
                "{} is missing from the data folder",
                p.display()
            );
            Some(p)
        }
        Err(why) => {
            assert!(
                std::env::var_os("CI").is_none(),
                "CI must have the real data: {why}"
            );
            eprintln!("SKIPPED: {why}");
            None
        }
    }
}
