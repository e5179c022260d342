//! # crownsmith-mesh
//!
//! The geometry vocabulary of crownsmith: indexed triangle meshes ([`TriMesh`]) and point clouds
//! ([`PointCloud`]) in **millimetres**, readers and writers for PLY, STL and OBJ that reject hostile
//! input with a typed [`MeshError`], deterministic area-weighted surface sampling,
//! nearest-neighbour queries over `kiddo` and topology checks
//! (manifoldness, boundary loops, components, watertightness, signed volume).
//!
//! It does not know about dental cases, models or grids: those live in the crates above it.
//!
//! ```
//! use crownsmith_mesh::{TriMesh, topology::MeshReport};
//! // A tetrahedron, outward oriented.
//! let mesh = TriMesh::new(
//!     vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
//!     vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
//! ).unwrap();
//! let report = MeshReport::of(&mesh);
//! assert!(report.watertight);
//! assert!((report.signed_volume - 1.0 / 6.0).abs() < 1e-9);
//! ```
//!
//! Features: none; everything is always built.
#![deny(unsafe_code)]
#![warn(missing_docs)]
// Index loops over x, y, z read better than iterator chains in geometry code.
#![allow(clippy::needless_range_loop)]

mod error;
pub mod io;
pub mod sample;
pub mod spatial;
pub mod topology;
mod types;

pub use error::MeshError;
pub use io::{MeshFormat, ReadLimits};
pub use types::{Aabb, PointCloud, TriMesh};

/// Result alias of this crate.
pub type Result<T, E = MeshError> = std::result::Result<T, E>;
