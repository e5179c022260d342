//! The error type of mesh I/O and construction.

/// Everything that can go wrong while reading, validating or writing a mesh.
///
/// `source_name` is the file path, or the request field the bytes came from, so that the message
/// tells the user which input is wrong. Each message ends with what to do about it.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MeshError {
    /// The file could not be opened, read or written.
    #[error("{source_name}: cannot access the file: {error}")]
    Io {
        /// File path or field name.
        source_name: String,
        /// The underlying I/O error.
        #[source]
        error: std::io::Error,
    },
    /// The content is not a valid file of the stated format.
    #[error(
        "{source_name}: not a valid {format} file: {detail}; re-export the mesh from the scanning or CAD software"
    )]
    Parse {
        /// File path or field name.
        source_name: String,
        /// Format that was being parsed.
        format: &'static str,
        /// What was wrong, with a line or byte position where known.
        detail: String,
    },
    /// The file ends before the data its header announces.
    #[error(
        "{source_name}: truncated {format} file: {detail}; the file was cut short (incomplete upload or copy), send it again"
    )]
    Truncated {
        /// File path or field name.
        source_name: String,
        /// Format that was being parsed.
        format: &'static str,
        /// What was missing.
        detail: String,
    },
    /// More vertices, faces or bytes than the configured limit.
    #[error(
        "{source_name}: {what} {count} exceeds the limit of {limit}; decimate the mesh or raise the limit if the file is genuine"
    )]
    TooLarge {
        /// File path or field name.
        source_name: String,
        /// "vertices", "faces" or "bytes".
        what: &'static str,
        /// The count found or declared.
        count: u64,
        /// The configured limit.
        limit: u64,
    },
    /// A face refers to a vertex that does not exist.
    #[error(
        "{source_name}: face {face} refers to vertex {index} but there are only {vertex_count} vertices; the file is corrupt, re-export it"
    )]
    IndexOutOfRange {
        /// File path or field name.
        source_name: String,
        /// Face number (0-based, after triangulation of polygons).
        face: usize,
        /// The offending index (as written in the file, converted to 0-based).
        index: i64,
        /// Number of vertices.
        vertex_count: usize,
    },
    /// A coordinate is NaN or infinite.
    #[error(
        "{source_name}: vertex {vertex} has a non-finite coordinate ({value}); the scan is corrupt, re-export it"
    )]
    NonFinite {
        /// File path or field name.
        source_name: String,
        /// Vertex number (0-based).
        vertex: usize,
        /// The value, printed.
        value: String,
    },
    /// The mesh has no vertices (or no faces where faces are required).
    #[error("{source_name}: {detail}; send a non-empty mesh")]
    Empty {
        /// File path or field name.
        source_name: String,
        /// What is empty.
        detail: String,
    },
    /// The format could not be determined from the extension or the content.
    #[error("{source_name}: unknown mesh format ({detail}); use a .ply, .stl or .obj file")]
    UnknownFormat {
        /// File path or field name.
        source_name: String,
        /// What was seen.
        detail: String,
    },
    /// A valid file uses a feature this reader does not support.
    #[error("{source_name}: unsupported {format} content: {detail}")]
    Unsupported {
        /// File path or field name.
        source_name: String,
        /// Format being parsed.
        format: &'static str,
        /// What is unsupported.
        detail: String,
    },
}
