//! An initial condition read from a file another run or another code wrote
//! (`initial.from_file`): a LAMMPS data file or a LAMMPS dump, whose last frame is taken.
//!
//! A dump (`ITEM: TIMESTEP` ...) names its columns in `ITEM: ATOMS`: `x`, `y` are
//! required; `vx`, `vy` (else at rest), `radius` or `diameter` (else d0) and `id` (rows in
//! id order) are read if present; other columns are ignored. `run --dump-every` writes such
//! dumps. A data file (`N atoms` in its header, an `Atoms` section) is read by its style
//! comment: `Atoms # sphere` rows are `id type diameter density x y z`, any other style
//! `id type x y z`; a `Velocities` section (`id vx vy vz ...`) sets the velocities. Lengths
//! are in `initial.from_file_length_m` metres (1e-3: the mm of `run --dump-every`),
//! velocities in that unit per second. Every malformed line is named by its number.

use msgs::scene::Sides;
use msgs::{ParticleState, Scene};

/// The states (id order, SI) of the file `scene.initial.from_file` names.
pub fn read(scene: &Scene, path: &str) -> Result<Vec<ParticleState>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        format!("initial.from_file = {path:?} cannot be read ({e}); give the path of a LAMMPS data file or dump")
    })?;
    let rows = if text.trim_start().starts_with("ITEM:") {
        dump(&text)
    } else {
        data(&text)
    }
    .map_err(|e| format!("{path}:{e}"))?;
    finish(scene, path, rows)
}

/// One particle as the file gives it, in the file's units; `diameter` None: d0.
#[derive(Debug, Clone, Copy)]
struct Row {
    line: usize,
    id: i64,
    x: f64,
    y: f64,
    vx: f64,
    vy: f64,
    diameter: Option<f64>,
}

fn number(line: usize, field: &str, what: &str) -> Result<f64, String> {
    field
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| format!("{line}: {what} is {field:?}, not a finite number"))
}

fn integer(line: usize, field: &str, what: &str) -> Result<i64, String> {
    field
        .parse::<i64>()
        .map_err(|_| format!("{line}: {what} is {field:?}, not an integer"))
}

/// The last frame of a dump.
fn dump(text: &str) -> Result<Vec<Row>, String> {
    let lines: Vec<&str> = text.lines().collect();
    let mut last = None;
    let mut k = 0;
    while k < lines.len() {
        let line = lines[k].trim();
        if line.starts_with("ITEM: NUMBER OF ATOMS") {
            let n_line = k + 1;
            let field = lines.get(n_line).map(|l| l.trim()).unwrap_or("");
            let n = integer(n_line + 1, field, "the number of atoms")?;
            if n < 0 {
                return Err(format!("{}: the number of atoms is negative", n_line + 1));
            }
            // Find this frame's ATOMS header.
            let mut h = n_line + 1;
            while h < lines.len() && !lines[h].trim().starts_with("ITEM: ATOMS") {
                h += 1;
            }
            if h >= lines.len() {
                return Err(format!("{}: a frame without an ITEM: ATOMS section", k + 1));
            }
            let columns: Vec<&str> = lines[h].trim()["ITEM: ATOMS".len()..]
                .split_whitespace()
                .collect();
            let col = |name: &str| columns.iter().position(|c| *c == name);
            let (Some(cx), Some(cy)) = (col("x").or(col("xu")), col("y").or(col("yu"))) else {
                return Err(format!(
                    "{}: ITEM: ATOMS names no x and y columns (it has: {})",
                    h + 1,
                    columns.join(" ")
                ));
            };
            let (cvx, cvy, cid) = (col("vx"), col("vy"), col("id"));
            let (cr, cd) = (col("radius"), col("diameter"));
            let n = n as usize;
            let mut rows = Vec::with_capacity(n);
            for r in 0..n {
                let at = h + 1 + r;
                let Some(l) = lines.get(at) else {
                    return Err(format!(
                        "{}: the frame ends after {r} of its {n} atoms",
                        lines.len()
                    ));
                };
                let f: Vec<&str> = l.split_whitespace().collect();
                if f.len() != columns.len() {
                    return Err(format!(
                        "{}: {} values for the {} columns of ITEM: ATOMS ({})",
                        at + 1,
                        f.len(),
                        columns.len(),
                        columns.join(" ")
                    ));
                }
                let get = |c: Option<usize>, what: &str| -> Result<Option<f64>, String> {
                    c.map(|c| number(at + 1, f[c], what)).transpose()
                };
                let diameter = match (get(cr, "radius")?, get(cd, "diameter")?) {
                    (Some(r), _) => Some(2.0 * r),
                    (None, d) => d,
                };
                rows.push(Row {
                    line: at + 1,
                    id: match cid {
                        Some(c) => integer(at + 1, f[c], "id")?,
                        None => r as i64 + 1,
                    },
                    x: number(at + 1, f[cx], "x")?,
                    y: number(at + 1, f[cy], "y")?,
                    vx: get(cvx, "vx")?.unwrap_or(0.0),
                    vy: get(cvy, "vy")?.unwrap_or(0.0),
                    diameter,
                });
            }
            last = Some(rows);
            k = h + 1 + n;
            continue;
        }
        k += 1;
    }
    last.ok_or_else(|| "1: a dump without an ITEM: NUMBER OF ATOMS".to_string())
}

/// A LAMMPS data file: its `Atoms` and `Velocities` sections.
fn data(text: &str) -> Result<Vec<Row>, String> {
    let lines: Vec<&str> = text.lines().collect();
    let strip = |l: &str| l.split('#').next().unwrap_or("").trim().to_string();
    let mut atoms: Option<usize> = None;
    let mut rows: Vec<Row> = Vec::new();
    let mut velocities: Vec<(usize, i64, f64, f64)> = Vec::new();
    let mut k = 1; // the first line is a comment
    let mut saw_atoms = false;
    while k < lines.len() {
        let raw = lines[k];
        let line = strip(raw);
        let section = line.split_whitespace().next().unwrap_or("");
        if let Some(n) = line.strip_suffix("atoms").map(str::trim) {
            if !n.is_empty() && !saw_atoms {
                atoms = Some(integer(k + 1, n, "the number of atoms")?.max(0) as usize);
                k += 1;
                continue;
            }
        }
        if section == "Atoms" || section == "Velocities" {
            let Some(n) = atoms else {
                return Err(format!(
                    "{}: the {section} section comes before the header's \"N atoms\" line",
                    k + 1
                ));
            };
            let sphere = section == "Atoms"
                && raw
                    .split('#')
                    .nth(1)
                    .is_some_and(|s| s.trim().starts_with("sphere"));
            saw_atoms |= section == "Atoms";
            // A blank line, then n rows.
            let mut at = k + 1;
            while at < lines.len() && strip(lines[at]).is_empty() {
                at += 1;
            }
            for r in 0..n {
                let Some(l) = lines.get(at + r) else {
                    return Err(format!(
                        "{}: the {section} section ends after {r} of its {n} rows",
                        lines.len()
                    ));
                };
                let f: Vec<String> = strip(l).split_whitespace().map(String::from).collect();
                let line_no = at + r + 1;
                let need = match (section, sphere) {
                    ("Atoms", true) => 7,
                    ("Atoms", false) => 5,
                    _ => 4,
                };
                if f.len() < need {
                    return Err(format!(
                        "{line_no}: {} values where the {section} section{} needs at least {need}",
                        f.len(),
                        if sphere {
                            " (atom style sphere: id type diameter density x y z)"
                        } else {
                            ""
                        }
                    ));
                }
                let id = integer(line_no, &f[0], "id")?;
                if section == "Atoms" {
                    let (dc, xc) = if sphere { (Some(2), 4) } else { (None, 2) };
                    rows.push(Row {
                        line: line_no,
                        id,
                        x: number(line_no, &f[xc], "x")?,
                        y: number(line_no, &f[xc + 1], "y")?,
                        vx: 0.0,
                        vy: 0.0,
                        diameter: dc.map(|c| number(line_no, &f[c], "diameter")).transpose()?,
                    });
                } else {
                    velocities.push((
                        line_no,
                        id,
                        number(line_no, &f[1], "vx")?,
                        number(line_no, &f[2], "vy")?,
                    ));
                }
            }
            k = at + n;
            continue;
        }
        k += 1;
    }
    if !saw_atoms {
        return Err(format!(
            "{}: no Atoms section (is it a LAMMPS data file?)",
            lines.len()
        ));
    }
    for (line, id, vx, vy) in velocities {
        let Some(row) = rows.iter_mut().find(|r| r.id == id) else {
            return Err(format!(
                "{line}: velocity of atom {id}, which the Atoms section does not list"
            ));
        };
        row.vx = vx;
        row.vy = vy;
    }
    Ok(rows)
}

/// Id order, SI units, the scene's count and box.
fn finish(scene: &Scene, path: &str, mut rows: Vec<Row>) -> Result<Vec<ParticleState>, String> {
    let n = scene.particles.count as usize;
    if rows.len() != n {
        return Err(format!(
            "{path} holds {} particles, the scene has particles.count = {n}; set particles.count = {}",
            rows.len(),
            rows.len()
        ));
    }
    rows.sort_by_key(|r| r.id);
    if let Some(w) = rows.windows(2).find(|w| w[0].id == w[1].id) {
        return Err(format!(
            "{path}:{}: atom id {} appears twice (also line {})",
            w[1].line, w[1].id, w[0].line
        ));
    }
    let unit = scene.initial.from_file_length_m;
    let (width, d0) = (scene.width(), scene.d0());
    let periodic = scene.container.sides == Sides::Periodic;
    rows.iter()
        .map(|r| {
            let x_unwrapped = r.x * unit;
            let mut x = x_unwrapped;
            if periodic {
                x = x.rem_euclid(width);
                if x >= width {
                    x = 0.0;
                }
            } else if !(0.0..=width).contains(&x) {
                return Err(format!(
                    "{path}:{}: x = {} ({x:.6e} m) lies outside the box [0, {width:.6e}] m between the walls; \
                     check initial.from_file_length_m ({unit} m per file unit) and container.width_d0",
                    r.line, r.x
                ));
            }
            let diameter = r.diameter.map_or(d0, |d| d * unit);
            if diameter <= 0.0 || !diameter.is_finite() {
                return Err(format!("{path}:{}: diameter {diameter:e} m is not positive", r.line));
            }
            Ok(ParticleState {
                x,
                y: r.y * unit,
                vx: r.vx * unit,
                vy: r.vy * unit,
                x_unwrapped,
                diameter,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dump_takes_the_last_frame_and_names_bad_lines() {
        let frame = |step: u64, x: f64| {
            format!(
                "ITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ATOMS\n2\nITEM: BOX BOUNDS pp ff pp\n0 10\n0 5\n-0.5 0.5\n\
                 ITEM: ATOMS id type x y z vx vy vz radius\n2 1 {x} 2 0 3 4 0 0.5\n1 1 1 1 0 0 0 0 0.5\n"
            )
        };
        let text = frame(0, 7.0) + &frame(10, 8.0);
        let rows = dump(&text).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(
            (rows[0].id, rows[0].x, rows[0].vx, rows[0].diameter),
            (2, 8.0, 3.0, Some(1.0))
        );
        let bad = text.replace("2 1 8 2 0 3 4 0 0.5", "2 1 8 oops 0 3 4 0 0.5");
        let e = dump(&bad).unwrap_err();
        assert!(e.starts_with("21: y is \"oops\""), "{e}");
        let short = text.replace("2 1 8 2 0 3 4 0 0.5", "2 1 8 2");
        let e = dump(&short).unwrap_err();
        assert!(e.starts_with("21: 4 values for the 9 columns"), "{e}");
    }

    #[test]
    fn data_file_sphere_style_with_velocities() {
        let text = "LAMMPS data\n\n2 atoms\n1 atom types\n\n0 10 xlo xhi\n\nAtoms # sphere\n\n\
                    1 1 1.0 1.0 1.5 2.5 0\n2 1 0.8 1.0 3.5 4.5 0\n\nVelocities\n\n2 0.5 -0.5 0 0 0 0\n1 1 2 0 0 0 0\n";
        let rows = data(text).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(
            (rows[1].x, rows[1].y, rows[1].diameter),
            (3.5, 4.5, Some(0.8))
        );
        assert_eq!((rows[1].vx, rows[1].vy), (0.5, -0.5));
        assert_eq!((rows[0].vx, rows[0].vy), (1.0, 2.0));
        let e = data(&text.replace("2 1 0.8 1.0 3.5 4.5 0", "2 1 0.8 1.0 3.5")).unwrap_err();
        assert!(e.starts_with("11: 5 values"), "{e}");
        let e = data("x\n\n2 atoms\n\nAtoms\n\n1 1 0 0 0\n").unwrap_err();
        assert!(e.contains("ends after 1 of its 2 rows"), "{e}");
    }
}
