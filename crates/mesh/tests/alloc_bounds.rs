//! Memory a reader may take is bounded by the bytes it was given, not by what a header or a
//! polygon claims: measured with a counting global allocator. One test in this binary, so that no
//! other test allocates concurrently.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use crownsmith_mesh::ReadLimits;
use crownsmith_mesh::io::read_bytes;

struct Counting;

static CURRENT: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

// SAFETY: delegates to the system allocator; only counts bytes.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let now = CURRENT.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
        PEAK.fetch_max(now, Ordering::Relaxed);
        // SAFETY: same layout contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        CURRENT.fetch_sub(layout.size(), Ordering::Relaxed);
        // SAFETY: `ptr` was allocated by `System.alloc` with `layout`.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static A: Counting = Counting;

/// Peak bytes allocated while `f` runs, above what was allocated before.
fn peak_during(f: impl FnOnce()) -> usize {
    let base = CURRENT.load(Ordering::Relaxed);
    PEAK.store(base, Ordering::Relaxed);
    f();
    PEAK.load(Ordering::Relaxed).saturating_sub(base)
}

fn polygon_obj(n: usize, format: &str) -> Vec<u8> {
    let mut s = String::from("v 0 0 0\nv 1 0 0\nv 0 1 0\n");
    match format {
        "obj" => {
            s += "f";
            for i in 0..n {
                s += [" 1", " 2", " 3"][i % 3];
            }
            s += "\n";
        }
        _ => {
            s = String::from("solid x\nfacet normal 0 0 1\nouter loop\n");
            for i in 0..n {
                s += ["vertex 0 0 0\n", "vertex 1 0 0\n", "vertex 0 1 0\n"][i % 3];
            }
            s += "endloop\nendfacet\nendsolid x\n";
        }
    }
    s.into_bytes()
}

#[test]
fn a_huge_polygon_over_the_face_limit_is_refused_before_it_is_triangulated() {
    let lim = ReadLimits {
        max_faces: 1000,
        ..ReadLimits::default()
    };
    for format in ["obj", "stl"] {
        let bytes = polygon_obj(300_000, format);
        let mut result = None;
        let peak = peak_during(|| result = Some(read_bytes(&bytes, None, "x", &lim)));
        let r = result.expect("ran");
        assert!(r.is_err(), "{format}: over the face limit");
        // Triangulating first would allocate 12 bytes per index (≥ 3.6 MB) before checking.
        assert!(
            peak < 256 * 1024,
            "{format}: {peak} bytes allocated for a {} byte input refused on its face count",
            bytes.len()
        );
    }
}
