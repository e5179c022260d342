//! Reading a case folder (`crownsmith-case/1`, `shared/design/CASE_FORMAT.md`).

use std::path::{Path, PathBuf};

use crownsmith_mesh::{ReadLimits, TriMesh, io};

use crate::PipelineError;

/// A case: meshes in mm, scanner frame; the margin line as read (float64).
#[derive(Debug, Clone)]
pub struct Case {
    /// `case_id` from case.json (or the folder name).
    pub case_id: String,
    /// FDI tooth number 11–48, 0 = unknown.
    pub tooth_fdi: u32,
    /// Scan of the prepared arch (a point cloud has no faces).
    pub master: TriMesh,
    /// Scan of the opposing arch, in occlusion.
    pub antagonist: TriMesh,
    /// The prepared tooth.
    pub die: TriMesh,
    /// The margin line: ordered, implicitly closed, `#N × 3` mm.
    pub margin: Vec<[f64; 3]>,
    /// The ground-truth crown, when the case has one.
    pub crown_gt: Option<TriMesh>,
}

fn case_err(path: &Path, reason: impl Into<String>) -> PipelineError {
    PipelineError::Case {
        path: path.display().to_string(),
        reason: reason.into(),
    }
}

/// Reads a margin line file: one `x y z` per line (blank lines and `#` comments skipped).
///
/// # Errors
/// [`PipelineError::Case`] naming the file and line.
pub fn read_margin(path: &Path) -> Result<Vec<[f64; 3]>, PipelineError> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        case_err(
            path,
            format!("cannot read: {e}; check the margin_line name in case.json"),
        )
    })?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let parts: Vec<&str> = line.split_whitespace().collect();
        if parts.len() != 3 {
            return Err(case_err(
                path,
                format!(
                    "line {} has {} numbers, expected 'x y z'",
                    i + 1,
                    parts.len()
                ),
            ));
        }
        let mut p = [0.0; 3];
        for (k, s) in parts.iter().enumerate() {
            p[k] = s.parse().map_err(|e| {
                case_err(path, format!("line {}: {s:?} is not a number ({e})", i + 1))
            })?;
        }
        out.push(p);
    }
    Ok(out)
}

/// Reads `DIR/case.json` and the files it names. Meshes are checked by [`crate::validate_case`]
/// later; this only reads.
///
/// # Errors
/// [`PipelineError::Case`] naming the file: missing, unreadable, wrong format or units.
pub fn load_case(dir: &Path, limits: &ReadLimits) -> Result<Case, PipelineError> {
    let meta_path = dir.join("case.json");
    let text = std::fs::read_to_string(&meta_path).map_err(|e| {
        case_err(
            &meta_path,
            format!("cannot read ({e}); point to a case folder that contains case.json"),
        )
    })?;
    let meta: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| case_err(&meta_path, format!("invalid JSON ({e})")))?;
    let fmt = meta.get("format").and_then(|v| v.as_str()).unwrap_or("");
    if fmt != "crownsmith-case/1" {
        return Err(case_err(
            &meta_path,
            format!("format is {fmt:?}, expected \"crownsmith-case/1\""),
        ));
    }
    let units = meta.get("units").and_then(|v| v.as_str()).unwrap_or("mm");
    if units != "mm" {
        return Err(case_err(
            &meta_path,
            format!(
                "units is {units:?}, only \"mm\" is supported; convert the case to millimetres"
            ),
        ));
    }
    let file = |key: &str, required: bool| -> Result<Option<PathBuf>, PipelineError> {
        match meta.get(key) {
            Some(serde_json::Value::String(s)) => Ok(Some(dir.join(s))),
            Some(_) => Err(case_err(
                &meta_path,
                format!("entry {key:?} must be a file name"),
            )),
            None if required => Err(case_err(
                &meta_path,
                format!("required entry {key:?} is missing"),
            )),
            None => Ok(None),
        }
    };
    let mesh = |key: &str| -> Result<TriMesh, PipelineError> {
        let Some(p) = file(key, true)? else {
            return Err(case_err(
                &meta_path,
                format!("required entry {key:?} is missing"),
            ));
        };
        Ok(io::read_path(&p, limits)
            .map_err(|e| case_err(&p, e.to_string()))?
            .into_mesh())
    };
    let master = mesh("master_arch")?;
    let antagonist = mesh("antagonist_arch")?;
    let die = mesh("die")?;
    let margin_path = file("margin_line", true)?.unwrap_or_default();
    let margin = read_margin(&margin_path)?;
    let crown_gt = match file("crown_gt", false)? {
        Some(p) if p.exists() => Some(
            io::read_path(&p, limits)
                .map_err(|e| case_err(&p, e.to_string()))?
                .into_mesh(),
        ),
        _ => None,
    };
    let tooth_fdi = meta.get("tooth_fdi").and_then(|v| v.as_u64()).unwrap_or(0) as u32;
    let case_id = meta
        .get("case_id")
        .and_then(|v| v.as_str())
        .map(str::to_string)
        .unwrap_or_else(|| {
            dir.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        });
    Ok(Case {
        case_id,
        tooth_fdi,
        master,
        antagonist,
        die,
        margin,
        crown_gt,
    })
}
