//! Files replaced whole: written beside their final name and renamed over it, so a reader,
//! a kill or a crash sees the previous complete file or the new one, never half of one.
//! The tables ([`crate::csv`]), the figures ([`crate::plot`]) and the summaries
//! ([`crate::outputs`]) all write this way.

use std::path::{Path, PathBuf};

/// `dir/.name.tmp.ext` next to `path = dir/name.ext`: same directory (so the rename is
/// atomic), same extension (plotters picks the image encoder by it).
pub fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = path
        .extension()
        .map(|e| format!(".{}", e.to_string_lossy()))
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp{ext}"))
}

/// Writes `bytes` to `path` through a temporary file, flushed to disk, and a rename: a
/// reader, a kill or a crash sees the previous complete file or the new one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let tmp = temp_path(path);
    let mut file = std::fs::File::create(&tmp)?;
    file.write_all(bytes)?;
    file.sync_all()?;
    std::fs::rename(&tmp, path)
}
