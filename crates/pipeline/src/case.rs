//! Reading a case folder (`crownsmith-case/1`, `shared/design/CASE_FORMAT.md`).

use std::path::{Path, PathBuf};

use crownsmith_mesh::{MeshFormat, ReadLimits, TriMesh, io};
use serde::{Deserialize, Serialize};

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
    /// The margin line: ordered, implicitly closed, `#N × 3` mm, scanner frame. Empty = not
    /// given: [`crate::Pipeline::generate`] then detects it on the die first (see
    /// [`Case::detect_margin`]).
    pub margin: Vec<[f64; 3]>,
    /// Where [`Case::margin`] came from: given with the case, or detected on the die.
    pub margin_source: MarginSource,
    /// The ground-truth crown, when the case has one.
    pub crown_gt: Option<TriMesh>,
}

/// Confidence below which a detected margin line is reported as a warning (issue 22).
pub const LOW_MARGIN_CONFIDENCE: f64 = 0.7;

/// Where a case's margin line came from.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "source", rename_all = "snake_case")]
pub enum MarginSource {
    /// Given with the case (`margin_line.xyz`, `--margin`, the request's `margin_line`).
    #[default]
    Given,
    /// Detected on the die by [`crownsmith_margin::detect_margin`] because none was given.
    Detected {
        /// 0 (a guess) to 1 (a clear crest all around the loop); below
        /// [`LOW_MARGIN_CONFIDENCE`] the pipeline warns.
        confidence: f64,
        /// Unit insertion axis the detector assumed, scanner frame, pointing occlusally.
        axis: [f64; 3],
        /// Why the confidence is low (`None` when it is 0.7 or more).
        reason: Option<String>,
    },
}

impl MarginSource {
    /// One line for reports: "margin given" or "margin detected (confidence 0.94)".
    pub fn summary(&self) -> String {
        match self {
            MarginSource::Given => "margin given".to_string(),
            MarginSource::Detected { confidence, .. } => {
                format!("margin detected (confidence {confidence:.2})")
            }
        }
    }

    /// The warning for a detected margin of low confidence (`None` otherwise).
    pub fn warning(&self) -> Option<String> {
        match self {
            MarginSource::Detected {
                confidence, reason, ..
            } if *confidence < LOW_MARGIN_CONFIDENCE => Some(format!(
                "margin detected on the die with low confidence {confidence:.2} (below {LOW_MARGIN_CONFIDENCE}){}; check the margin line in CAD or give it (margin_line.xyz / margin_line)",
                reason
                    .as_deref()
                    .map_or(String::new(), |r| format!(": {r}"))
            )),
            _ => None,
        }
    }
}

impl Case {
    /// Detects the margin line on [`Case::die`] (with [`Case::tooth_fdi`] when known) and
    /// stores it in [`Case::margin`] (mm, scanner frame) with [`MarginSource::Detected`];
    /// the previous margin is replaced. Default [`crownsmith_margin::DetectOptions`].
    ///
    /// # Errors
    /// [`crownsmith_margin::MarginError`]: the die is invalid, too small or too large, or has
    /// no closed crest around its axis (the message says why and what to do); the case is left
    /// unchanged.
    pub fn detect_margin(&mut self) -> Result<(), crownsmith_margin::MarginError> {
        let fdi = u8::try_from(self.tooth_fdi).ok().filter(|&f| f != 0);
        let d = crownsmith_margin::detect_margin(
            &self.die,
            fdi,
            &crownsmith_margin::DetectOptions::default(),
        )?;
        self.margin = d.points;
        self.margin_source = MarginSource::Detected {
            confidence: d.confidence,
            axis: d.axis,
            reason: d.reason,
        };
        Ok(())
    }
}

fn case_err(path: &Path, reason: impl Into<String>) -> PipelineError {
    PipelineError::Case {
        path: path.display().to_string(),
        reason: reason.into(),
    }
}

/// Largest `case.json`, bytes (a real one is under 2 kB).
pub const MAX_CASE_JSON_BYTES: u64 = 1 << 20;
/// Largest margin-line file, bytes (a 10,000-point margin is ~300 kB).
pub const MAX_MARGIN_BYTES: u64 = 16 << 20;

/// Text from a file made safe for a message: control characters escaped, at most 40 characters.
/// Messages of case errors go to logs and to `report.json`/`report.csv`, so they never carry more
/// of a file than that.
fn quoted(text: &str) -> String {
    let mut out: String = text
        .chars()
        .take(40)
        .flat_map(char::escape_default)
        .collect();
    if text.chars().nth(40).is_some() {
        out.push('…');
    }
    out
}

/// Reads the file `path` whole, with a size cap, refusing anything but a regular file.
///
/// The file is opened without following a final symlink and, on Unix, with `O_NONBLOCK` (a FIFO
/// would otherwise block the open until a writer comes); its type is checked on the open handle
/// (`/dev/zero` reports size 0 and never ends), and the read stops at `cap + 1` bytes whatever
/// the metadata said.
///
/// # Errors
/// [`PipelineError::Case`] naming `path`: cannot open, not a regular file, larger than `cap`.
pub fn read_capped(path: &Path, cap: u64) -> Result<Vec<u8>, PipelineError> {
    use std::io::Read;
    let mut open = std::fs::OpenOptions::new();
    open.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        open.custom_flags(libc::O_NONBLOCK | libc::O_NOFOLLOW);
    }
    let file = open
        .open(path)
        .map_err(|e| case_err(path, format!("cannot open ({e})")))?;
    let meta = file
        .metadata()
        .map_err(|e| case_err(path, format!("cannot stat ({e})")))?;
    if !meta.is_file() {
        return Err(case_err(
            path,
            "is not a regular file (a device, FIFO, socket or folder); a case may only name regular files",
        ));
    }
    if meta.len() > cap {
        return Err(case_err(
            path,
            format!(
                "is {} bytes, more than the limit of {cap}; decimate the mesh or raise the limit",
                meta.len()
            ),
        ));
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(cap + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| case_err(path, format!("cannot read ({e})")))?;
    if bytes.len() as u64 > cap {
        return Err(case_err(
            path,
            format!(
                "holds more than the limit of {cap} bytes; decimate the mesh or raise the limit"
            ),
        ));
    }
    Ok(bytes)
}

/// The file a `case.json` entry names, confined to the case folder `dir`.
///
/// The name must be a relative path of plain components (no absolute path, no `..`, not empty),
/// and after resolving symlinks it must still lie inside `dir`; a symlink inside the folder to a
/// file inside it is fine.
///
/// # Errors
/// [`PipelineError::Case`] naming `case.json` and the entry; nothing outside `dir` is opened.
pub fn case_file(dir: &Path, key: &str, name: &str) -> Result<PathBuf, PipelineError> {
    use std::path::Component;
    let meta_path = dir.join("case.json");
    let rel = Path::new(name);
    let plain = !name.is_empty()
        && rel
            .components()
            .all(|c| matches!(c, Component::Normal(_) | Component::CurDir));
    if !plain {
        return Err(case_err(
            &meta_path,
            format!(
                "entry {key:?} must name a file inside the case folder (a relative path without `..`), not \"{}\"",
                quoted(name)
            ),
        ));
    }
    let joined = dir.join(rel);
    let real_dir = dir
        .canonicalize()
        .map_err(|e| case_err(dir, format!("cannot resolve the case folder ({e})")))?;
    match joined.canonicalize() {
        Ok(real) if !real.starts_with(&real_dir) => Err(case_err(
            &joined,
            format!(
                "entry {key:?} resolves (through a symlink) outside the case folder; copy the file into the case folder"
            ),
        )),
        Ok(real) => Ok(real),
        // Missing or unreadable: opening it gives the precise error, naming the file.
        Err(_) => Ok(joined),
    }
}

/// Reads a margin line file: one `x y z` per line (blank lines and `#` comments skipped).
///
/// # Errors
/// [`PipelineError::Case`] naming the file and line.
pub fn read_margin(path: &Path) -> Result<Vec<[f64; 3]>, PipelineError> {
    let bytes = read_capped(path, MAX_MARGIN_BYTES).map_err(|e| match e {
        PipelineError::Case { path, reason } => PipelineError::Case {
            path,
            reason: format!("{reason}; check the margin_line name in case.json"),
        },
        other => other,
    })?;
    parse_margin(&bytes, path)
}

/// Parses margin-line text (see [`read_margin`]); `path` only names the input in errors.
///
/// # Errors
/// [`PipelineError::Case`] naming `path` and the line; no content is quoted.
pub fn parse_margin(bytes: &[u8], path: &Path) -> Result<Vec<[f64; 3]>, PipelineError> {
    let text = std::str::from_utf8(bytes).map_err(|e| {
        case_err(
            path,
            format!("is not UTF-8 text ({e}); write one `x y z` per line"),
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
                    "line {} has {} fields, expected 'x y z'",
                    i + 1,
                    parts.len()
                ),
            ));
        }
        let mut p = [0.0; 3];
        for (k, s) in parts.iter().enumerate() {
            p[k] = s.parse().map_err(|_| {
                case_err(
                    path,
                    format!("line {}: field {} is not a number", i + 1, k + 1),
                )
            })?;
        }
        out.push(p);
    }
    Ok(out)
}

/// Reads `DIR/case.json` and the files it names — only regular files inside `DIR` (see
/// [`case_file`] and [`read_capped`]), each at most `limits.max_bytes`. Meshes are checked by
/// [`crate::validate_case`] later; this only reads — except that a case.json without a
/// `margin_line` entry has the margin detected on the die ([`Case::detect_margin`], issue 22;
/// [`Case::margin_source`] says so, with the confidence). Error messages name files and lines,
/// never quote their content.
///
/// # Errors
/// [`PipelineError::Case`] naming the file: missing, unreadable, outside the folder, not a
/// regular file, too large, wrong format or units; a `margin_line` entry naming a missing or
/// empty file; without the entry, a die on which no margin could be detected (the die file is
/// named, with why).
pub fn load_case(dir: &Path, limits: &ReadLimits) -> Result<Case, PipelineError> {
    let meta_path = dir.join("case.json");
    let raw = read_capped(&meta_path, MAX_CASE_JSON_BYTES).map_err(|e| match e {
        PipelineError::Case { path, reason } => PipelineError::Case {
            path,
            reason: format!("{reason}; point to a case folder that contains case.json"),
        },
        other => other,
    })?;
    let meta: serde_json::Value = serde_json::from_slice(&raw).map_err(|e| {
        case_err(
            &meta_path,
            format!(
                "invalid JSON ({:?} error at line {} column {})",
                e.classify(),
                e.line(),
                e.column()
            ),
        )
    })?;
    let fmt = meta.get("format").and_then(|v| v.as_str()).unwrap_or("");
    if fmt != "crownsmith-case/1" {
        return Err(case_err(
            &meta_path,
            "entry \"format\" is missing or not \"crownsmith-case/1\" (the only version read)",
        ));
    }
    let units = meta.get("units").and_then(|v| v.as_str()).unwrap_or("mm");
    if units != "mm" {
        return Err(case_err(
            &meta_path,
            "entry \"units\" is not \"mm\", the only unit supported; convert the case to millimetres",
        ));
    }
    let file = |key: &str, required: bool| -> Result<Option<PathBuf>, PipelineError> {
        match meta.get(key) {
            Some(serde_json::Value::String(s)) => case_file(dir, key, s).map(Some),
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
    let read_mesh = |p: &Path| -> Result<TriMesh, PipelineError> {
        let bytes = read_capped(p, limits.max_bytes)?;
        let name = p.display().to_string();
        Ok(
            io::read_bytes(&bytes, MeshFormat::from_extension(p), &name, limits)
                .map_err(|e| case_err(p, mesh_reason(&e.to_string(), &name)))?
                .into_mesh(),
        )
    };
    let mesh = |key: &str| -> Result<TriMesh, PipelineError> {
        let Some(p) = file(key, true)? else {
            return Err(case_err(
                &meta_path,
                format!("required entry {key:?} is missing"),
            ));
        };
        read_mesh(&p)
    };
    let master = mesh("master_arch")?;
    let antagonist = mesh("antagonist_arch")?;
    let die = mesh("die")?;
    // No `margin_line` entry: the margin is detected on the die below (issue 22). An entry
    // naming a missing file stays an error (a typo must not silently turn into a detection).
    let margin = match file("margin_line", false)? {
        Some(p) => match read_margin(&p) {
            Err(PipelineError::Case { path, reason }) if !p.exists() => {
                return Err(PipelineError::Case {
                    path,
                    reason: format!(
                        "{reason}; or remove the \"margin_line\" entry from case.json to detect the margin on the die"
                    ),
                });
            }
            Ok(m) if m.is_empty() => {
                return Err(case_err(
                    &p,
                    "holds no point; write one \"x y z\" per line, or remove the \"margin_line\" entry from case.json to detect the margin on the die",
                ));
            }
            other => Some(other?),
        },
        None => None,
    };
    let crown_gt = match file("crown_gt", false)? {
        Some(p) if p.exists() => Some(read_mesh(&p)?),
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
    let given = margin.is_some();
    let mut case = Case {
        case_id,
        tooth_fdi,
        master,
        antagonist,
        die,
        margin: margin.unwrap_or_default(),
        margin_source: MarginSource::Given,
        crown_gt,
    };
    if !given {
        let die_path = file("die", true)?.unwrap_or_default();
        case.detect_margin().map_err(|e| {
            case_err(
                &die_path,
                format!(
                    "case.json has no \"margin_line\" entry and the margin could not be detected on this die: {e}; or add margin_line.xyz (one \"x y z\" per line, mm) to the case"
                ),
            )
        })?;
    }
    Ok(case)
}

/// A mesh reader's message without its leading source name (the case error names the file),
/// control characters escaped and cut at 300 characters.
fn mesh_reason(msg: &str, name: &str) -> String {
    let m = msg.strip_prefix(&format!("{name}: ")).unwrap_or(msg);
    let mut out: String = m
        .chars()
        .take(300)
        .flat_map(|c| {
            if c.is_control() {
                c.escape_default().collect::<Vec<_>>()
            } else {
                vec![c]
            }
        })
        .collect();
    if m.chars().nth(300).is_some() {
        out.push('…');
    }
    out
}
