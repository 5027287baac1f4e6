//! The results folder of a run (`run`, `launch`): checked before the first step, replaced
//! whole by `--force`, and emptied of partial files when the disk fills.

use std::path::Path;

/// Bytes written (and removed again) to prove the folder takes data: on a full disk even a
/// small file fails, while creating an empty one may still succeed.
const PROBE_BYTES: usize = 64 << 10;

/// Whether an entry of a results folder is part of a result: the tables, figures, summaries
/// and exports a run writes, the `epoch-NN` and `run-N` folders of the bus analysis, the
/// VTK series and the hidden temporaries of atomic writes. Anything else (a user's notes,
/// a scene file) is not touched by `--force`, and neither are the records a sweep keeps in
/// each point's folder (`point.json`, `refused.json`): the sweep runs the point with
/// `--force` and reads its record back afterwards.
pub fn is_result_entry(name: &str, is_dir: bool) -> bool {
    if !is_dir && [crate::sweep::POINT, crate::sweep::REFUSED].contains(&name) {
        return false;
    }
    let numbered = |stem: &str| {
        name.strip_prefix(stem)
            .is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
    };
    if is_dir {
        return numbered("epoch-") || numbered("run-") || name == "vtk";
    }
    if name.starts_with('.') && name.contains(".tmp") {
        return true;
    }
    let ext = Path::new(name)
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("");
    matches!(
        ext,
        "json" | "csv" | "png" | "svg" | "gif" | "lammpstrj" | "pvd" | "vtu" | "vtp" | "trace"
    )
}

/// Removes every result entry of `out` (see [`is_result_entry`]); returns how many.
pub fn clear_results(out: &Path) -> std::io::Result<usize> {
    let entries = match std::fs::read_dir(out) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(e),
    };
    let mut removed = 0;
    for e in entries.flatten() {
        let is_dir = e.file_type().map(|t| t.is_dir()).unwrap_or(false);
        if !is_result_entry(&e.file_name().to_string_lossy(), is_dir) {
            continue;
        }
        if is_dir {
            std::fs::remove_dir_all(e.path())?;
        } else {
            std::fs::remove_file(e.path())?;
        }
        removed += 1;
    }
    Ok(removed)
}

/// Makes `out` ready before any step is computed: a folder (created if missing) that takes
/// data, emptied of an earlier result when `force`. The messages say what is wrong and
/// what to do.
pub fn prepare(out: &Path, force: bool) -> anyhow::Result<()> {
    let shown = out.display();
    if out.exists() && !out.is_dir() {
        anyhow::bail!("--out {shown} is a file, not a folder; choose a folder for the results");
    }
    std::fs::create_dir_all(out).map_err(|e| {
        anyhow::anyhow!(
            "cannot create the results folder --out {shown}: {e}; choose a writable folder"
        )
    })?;
    let probe = out.join(".write-probe.tmp");
    let written = std::fs::write(&probe, vec![0u8; PROBE_BYTES])
        .and_then(|()| std::fs::File::open(&probe)?.sync_all());
    let _ = std::fs::remove_file(&probe);
    if let Err(e) = written {
        anyhow::bail!(
            "the results folder --out {shown} does not take data ({e}){}; nothing was computed",
            if is_disk_full_io(&e) {
                ": free some space or choose another folder"
            } else {
                ": choose a writable folder"
            }
        );
    }
    if force {
        clear_results(out).map_err(|e| {
            anyhow::anyhow!("--force: cannot remove the earlier result in {shown}: {e}")
        })?;
    }
    Ok(())
}

fn is_disk_full_io(e: &std::io::Error) -> bool {
    matches!(e.raw_os_error(), Some(libc::ENOSPC) | Some(libc::EDQUOT))
        || e.kind() == std::io::ErrorKind::StorageFull
}

/// Whether an error comes from a full disk (ENOSPC, or a quota).
pub fn is_disk_full(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(is_disk_full_io)
            || c.to_string().contains("No space left on device")
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_are_told_from_other_files() {
        for (name, dir) in [
            ("summary.json", false),
            ("blocks.csv", false),
            ("snapshot.png", false),
            ("field.svg", false),
            (".displacements.tmp.png", false),
            ("epoch-01", true),
            ("run-12", true),
            ("vtk", true),
        ] {
            assert!(is_result_entry(name, dir), "{name}");
        }
        for (name, dir) in [
            ("notes.txt", false),
            ("scene.toml", false),
            ("point.json", false),
            ("refused.json", false),
            ("epoch-", true),
            ("run-x", true),
            ("data", true),
        ] {
            assert!(!is_result_entry(name, dir), "{name}");
        }
    }

    #[test]
    fn force_replaces_the_whole_result_and_keeps_the_rest() {
        let dir = std::env::temp_dir().join(format!("outdir-unit-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("epoch-03")).unwrap();
        std::fs::create_dir_all(dir.join("run-1")).unwrap();
        std::fs::write(dir.join("epoch-03/summary.json"), "{}").unwrap();
        std::fs::write(dir.join("snapshot.png"), "x").unwrap();
        std::fs::write(dir.join("notes.txt"), "mine").unwrap();
        prepare(&dir, true).unwrap();
        let mut left: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        assert_eq!(left, ["notes.txt"]);
        let file = dir.join("notes.txt");
        assert!(prepare(&file, false)
            .unwrap_err()
            .to_string()
            .contains("is a file"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
