//! Direct O(N M) sums with the fast P2P kernels, in parallel over target blocks.

use crate::fmm::KernelKind;
use crate::kernel::{NormalTargets, Sources, Targets};
use rayon::prelude::*;

/// Direct sum of `kind` (with the wall image system when `wall`) at `targets` (`None`: at the
/// sources, self pair skipped). `density` is `n_sources x density_dim` row-major; `normals` as
/// in [`crate::Fmm::new`]. Returns `n_targets x target_dim` row-major.
///
/// # Panics
/// If `kind` needs normals and `normals` is `None`, or needs target normals
/// ([`direct_with_target_normals`]).
pub fn direct(
    kind: KernelKind,
    wall: bool,
    sources: &[[f64; 3]],
    normals: Option<&[[f64; 3]]>,
    targets: Option<&[[f64; 3]]>,
    density: &[f64],
) -> Vec<f64> {
    direct_with_target_normals(kind, wall, sources, normals, targets, None, density)
}

/// [`direct`] for the kinds that need a normal at each target (one row per target, per source
/// when `targets = None`), e.g. [`KernelKind::StokesletTraction`]; `target_normals` is ignored
/// by the other kinds.
///
/// # Panics
/// If a needed normal set is `None` or has the wrong length.
pub fn direct_with_target_normals(
    kind: KernelKind,
    wall: bool,
    sources: &[[f64; 3]],
    normals: Option<&[[f64; 3]]>,
    targets: Option<&[[f64; 3]]>,
    target_normals: Option<&[[f64; 3]]>,
    density: &[f64],
) -> Vec<f64> {
    let _span = tracing::info_span!("direct_sum").entered();
    let pairs = if wall {
        crate::fmm::coincident_pairs(sources, targets)
    } else {
        Vec::new()
    };
    let targets = targets.unwrap_or(sources);
    let k = kind.kernel();
    let ki = if wall { kind.image_kernel() } else { None };
    let tk = kind.target_kernels().map(|(real, image, _)| {
        let tn = target_normals.expect("target normals required");
        assert_eq!(tn.len(), targets.len(), "one target normal per target");
        (real, if wall { Some(image) } else { None }, tn)
    });
    let (dd, sd, td) = (kind.density_dim(), k.source_dim(), kind.target_dim());
    let n = sources.len();
    let mut q = vec![0.0; sd * n];
    for s in 0..n {
        for c in 0..dd {
            q[c * n + s] = density[s * dd + c];
        }
        for c in dd..sd {
            q[c * n + s] = normals.expect("normals required")[s][c - dd];
        }
    }
    let sx: [Vec<f64>; 3] = std::array::from_fn(|d| sources.iter().map(|p| p[d]).collect());
    let ix: Vec<f64> = sources.iter().map(|p| -p[2]).collect();
    let chunk = 64;
    let blocks: Vec<Vec<f64>> = targets
        .par_chunks(chunk)
        .enumerate()
        .map(|(bi, tb)| {
            let tx: [Vec<f64>; 3] = std::array::from_fn(|d| tb.iter().map(|p| p[d]).collect());
            let t = Targets {
                x: &tx[0],
                y: &tx[1],
                z: &tx[2],
            };
            let mut out = vec![0.0; td * tb.len()];
            if let Some((real, image, tn)) = &tk {
                let tn = &tn[bi * chunk..bi * chunk + tb.len()];
                let nn: [Vec<f64>; 3] = std::array::from_fn(|d| tn.iter().map(|p| p[d]).collect());
                let nt = NormalTargets {
                    t,
                    nx: &nn[0],
                    ny: &nn[1],
                    nz: &nn[2],
                };
                let src = |z| Sources {
                    x: &sx[0],
                    y: &sx[1],
                    z,
                    q: &q,
                };
                real.p2p(&src(&sx[2]), &nt, &mut out);
                if let Some(ki) = image {
                    ki.p2p(&src(&ix), &nt, &mut out);
                }
                return out;
            }
            k.p2p(
                &Sources {
                    x: &sx[0],
                    y: &sx[1],
                    z: &sx[2],
                    q: &q,
                },
                &t,
                &mut out,
            );
            if let Some(ki) = &ki {
                ki.p2p(
                    &Sources {
                        x: &sx[0],
                        y: &sx[1],
                        z: &ix,
                        q: &q,
                    },
                    &t,
                    &mut out,
                );
            }
            out
        })
        .collect();
    let mut res = vec![0.0; targets.len() * td];
    for (bi, blk) in blocks.iter().enumerate() {
        let m = blk.len() / td;
        for s in 0..m {
            for i in 0..td {
                res[(bi * chunk + s) * td + i] = blk[i * m + s];
            }
        }
    }
    if let Some((_, Some(ki), tn)) = &tk {
        crate::fmm::remove_self_images_n(ki.as_ref(), &pairs, targets, tn, density, &mut res);
    } else if let Some(ki) = &ki {
        let nv: Vec<[f64; 3]> = normals.map(|n| n.to_vec()).unwrap_or_default();
        crate::fmm::remove_self_images(ki.as_ref(), &pairs, targets, density, dd, &nv, &mut res);
    }
    res
}
