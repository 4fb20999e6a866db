//! Adaptive octree over three point sets (sources, image sources, targets) with the
//! interaction lists of Ying, Biros & Zorin (2004).
//!
//! Boxes are stored level by level (breadth first); every point set is sorted in Morton order
//! so that each box owns a contiguous range of each set. A box is split while it holds more than
//! `max_leaf` sources (real + image) or more than `max_leaf` targets, and the depth is below
//! [`MAX_LEVEL`]. Empty children are not created.
//!
//! Lists, for a target box `B` (only boxes with targets get lists, only boxes with sources
//! appear in them):
//! - `U(B)` (leaf `B`): leaves adjacent to `B`, including `B`: direct P2P;
//! - `V(B)`: children of the colleagues of `B`'s parent that are not adjacent to `B`: M2L;
//! - `W(B)` (leaf `B`): descendants of `B`'s colleagues whose parent is adjacent to `B` but which
//!   are not: their multipole evaluated at `B`'s targets (M2P);
//! - `X(B)`: the dual of `W`: leaves `A` with `B` in `W(A)`: `A`'s sources onto `B`'s local
//!   check surface (P2L).

use rayon::prelude::*;

/// Deepest level (Morton keys use 3 * 21 = 63 bits).
pub const MAX_LEVEL: u32 = 21;
const NONE: u32 = u32::MAX;

/// One box of the octree.
#[derive(Clone, Debug)]
pub struct OctBox {
    /// Level (root = 0).
    pub level: u32,
    /// Integer coordinates of the box at its level, in `[0, 2^level)`.
    pub anchor: [u32; 3],
    /// Parent index (`u32::MAX` for the root).
    pub parent: u32,
    /// Child indices by octant (`u32::MAX` if absent); octant bit 0 = x, 1 = y, 2 = z.
    pub children: [u32; 8],
    /// Ranges `[start, end)` in the Morton-sorted sources, images, targets.
    pub src: (usize, usize),
    /// Image-source range.
    pub img: (usize, usize),
    /// Target range.
    pub tgt: (usize, usize),
    /// Centre of the box.
    pub center: [f64; 3],
    /// Half-width of the box.
    pub half: f64,
}

impl OctBox {
    /// Whether the box has no children.
    pub fn is_leaf(&self) -> bool {
        self.children.iter().all(|&c| c == NONE)
    }
    /// Whether the box holds any (real or image) sources.
    pub fn has_sources(&self) -> bool {
        self.src.1 > self.src.0 || self.img.1 > self.img.0
    }
    /// Whether the box holds targets.
    pub fn has_targets(&self) -> bool {
        self.tgt.1 > self.tgt.0
    }
    /// Octant of the box within its parent (bit 0 = x, 1 = y, 2 = z).
    pub fn octant(&self) -> usize {
        (0..3).map(|d| ((self.anchor[d] & 1) << d) as usize).sum()
    }
}

/// The octree with its sorted point sets and interaction lists.
#[derive(Clone, Debug)]
pub struct Octree {
    /// Boxes, breadth first.
    pub boxes: Vec<OctBox>,
    /// `level_start[l]..level_start[l + 1]` are the boxes of level `l`.
    pub level_start: Vec<usize>,
    /// Permutations: sorted position -> original index, per set.
    pub src_perm: Vec<usize>,
    /// Image permutation (image `i` is the mirror of source `i`).
    pub img_perm: Vec<usize>,
    /// Target permutation.
    pub tgt_perm: Vec<usize>,
    /// Leaf boxes holding sources (real or image), in box order.
    pub src_leaves: Vec<u32>,
    /// Leaf boxes holding targets.
    pub tgt_leaves: Vec<u32>,
    /// U lists (indexed by box; empty unless leaf with targets).
    pub u: Vec<Vec<u32>>,
    /// V lists with the offset index (see [`offset_index`]).
    pub v: Vec<Vec<(u32, u16)>>,
    /// W lists.
    pub w: Vec<Vec<u32>>,
    /// X lists.
    pub x: Vec<Vec<u32>>,
    /// Root cube: lower corner and width.
    pub origin: [f64; 3],
    /// Root width.
    pub width: f64,
}

/// What one evaluation over a tree does, counted from its lists (logged at setup).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TreeWork {
    /// Boxes (each costs its translations: M2M, L2L and the M2L transforms).
    pub boxes: u64,
    /// P2P pairs with real sources (U lists).
    pub p2p_real: u64,
    /// P2P pairs with image sources.
    pub p2p_image: u64,
    /// Targets times the leaves of their U lists (so `u_entries / targets` is the mean number
    /// of neighbour leaves a target sees).
    pub u_entries: u64,
    /// Targets in leaves with a U list.
    pub targets: u64,
    /// M2L pairs (V lists).
    pub v_pairs: u64,
    /// Targets times multipoles evaluated there (W lists, M2P).
    pub m2p_targets: u64,
    /// Sources (real + image) put on local check surfaces (X lists, P2L).
    pub p2l_sources: u64,
}

/// Index in `0..343` of an M2L offset `k = anchor(source) - anchor(target)`, `k in [-3, 3]^3`.
pub fn offset_index(k: [i64; 3]) -> u16 {
    ((k[0] + 3) * 49 + (k[1] + 3) * 7 + (k[2] + 3)) as u16
}

/// Inverse of [`offset_index`].
pub fn offset_from_index(i: u16) -> [i64; 3] {
    let i = i as i64;
    [i / 49 - 3, (i / 7) % 7 - 3, i % 7 - 3]
}

fn spread(v: u64) -> u64 {
    // Interleave the low 21 bits of v with two zero bits between each.
    let mut x = v & 0x1f_ffff;
    x = (x | (x << 32)) & 0x1f00000000ffff;
    x = (x | (x << 16)) & 0x1f0000ff0000ff;
    x = (x | (x << 8)) & 0x100f00f00f00f00f;
    x = (x | (x << 4)) & 0x10c30c30c30c30c3;
    x = (x | (x << 2)) & 0x1249249249249249;
    x
}

fn morton(p: [f64; 3], origin: [f64; 3], width: f64) -> u64 {
    let n = (1u64 << MAX_LEVEL) as f64;
    let mut key = 0;
    for d in 0..3 {
        let c = ((p[d] - origin[d]) / width * n).floor();
        let c = c.clamp(0.0, n - 1.0) as u64;
        key |= spread(c) << d;
    }
    key
}

/// The Morton keys of `pts` sorted, and the permutation (sorted position -> index), ties
/// by index. The pairs `(key, index)` are sorted in place: sorting the indices by a key
/// looked up at each comparison was a cache miss a comparison (at 1e6 points 4x slower).
fn sort_set(pts: &[[f64; 3]], origin: [f64; 3], width: f64) -> (Vec<u64>, Vec<usize>) {
    let mut kp: Vec<(u64, usize)> = pts
        .iter()
        .enumerate()
        .map(|(i, &p)| (morton(p, origin, width), i))
        .collect();
    kp.par_sort_unstable();
    kp.into_iter().unzip()
}

/// A tree [`Octree::build_resized`] may keep instead of the first: its modelled cost, its
/// root width over the natural one and its leaf size.
struct Candidate {
    cost: f64,
    scale: f64,
    leaf: usize,
}

/// The three point sets (sources, images, targets) Morton-sorted in one root cube.
struct Sorted {
    keys: [Vec<u64>; 3],
    perms: [Vec<usize>; 3],
    origin: [f64; 3],
    width: f64,
}

impl Sorted {
    fn new(sets: [&[[f64; 3]]; 3], mid: [f64; 3], width: f64) -> Sorted {
        let origin: [f64; 3] = std::array::from_fn(|d| mid[d] - 0.5 * width);
        let (ks, ps) = sort_set(sets[0], origin, width);
        let (ki, pi) = sort_set(sets[1], origin, width);
        // Targets that are the sources (the usual evaluation at the sources) sort alike.
        let (kt, pt) = if std::ptr::eq(sets[2], sets[0]) {
            (ks.clone(), ps.clone())
        } else {
            sort_set(sets[2], origin, width)
        };
        Sorted {
            keys: [ks, ki, kt],
            perms: [ps, pi, pt],
            origin,
            width,
        }
    }

    fn keys(&self) -> [&[u64]; 3] {
        [&self.keys[0], &self.keys[1], &self.keys[2]]
    }
}

fn range_of(keys: &[u64], lo: u64, hi: u64, within: (usize, usize)) -> (usize, usize) {
    let s = &keys[within.0..within.1];
    let a = s.partition_point(|&k| k < lo);
    let b = s.partition_point(|&k| k < hi);
    (within.0 + a, within.0 + b)
}

/// Whether two boxes (any levels) touch or overlap (closed cubes), exactly in integers.
fn adjacent(a: &OctBox, b: &OctBox) -> bool {
    let (la, lb) = (a.level, b.level);
    let sa = 1u64 << (MAX_LEVEL - la);
    let sb = 1u64 << (MAX_LEVEL - lb);
    (0..3).all(|d| {
        let a0 = a.anchor[d] as u64 * sa;
        let b0 = b.anchor[d] as u64 * sb;
        a0 <= b0 + sb && b0 <= a0 + sa
    })
}

/// Boxes (breadth first) and level starts of the tree over Morton-sorted keys `[sources,
/// images, targets]` in the root cube of centre `mid` and width `width`: a box splits while it
/// holds more than `max_leaf` sources (real + image) or targets.
fn subdivide(
    keys: [&[u64]; 3],
    mid: [f64; 3],
    width: f64,
    max_leaf: usize,
) -> (Vec<OctBox>, Vec<usize>) {
    let max_leaf = max_leaf.max(1);
    let [ks, ki, kt] = keys;

    let mut boxes = vec![OctBox {
        level: 0,
        anchor: [0; 3],
        parent: NONE,
        children: [NONE; 8],
        src: (0, ks.len()),
        img: (0, ki.len()),
        tgt: (0, kt.len()),
        center: mid,
        half: 0.5 * width,
    }];
    let mut level_start = vec![0usize];
    let mut cur = 0..1usize;
    loop {
        level_start.push(cur.end);
        let mut next = Vec::new();
        for b in cur.clone() {
            let bx = boxes[b].clone();
            let count = ((bx.src.1 - bx.src.0) + (bx.img.1 - bx.img.0)).max(bx.tgt.1 - bx.tgt.0);
            if count <= max_leaf || bx.level >= MAX_LEVEL {
                continue;
            }
            let shift = 3 * (MAX_LEVEL - bx.level - 1);
            let base = {
                // Morton key prefix of this box.
                let mut k = 0u64;
                for d in 0..3 {
                    k |= spread(bx.anchor[d] as u64) << d;
                }
                k << (3 * (MAX_LEVEL - bx.level))
            };
            for o in 0..8u64 {
                let lo_k = base | (o << shift);
                let hi_k = lo_k + (1u64 << shift);
                let src = range_of(ks, lo_k, hi_k, bx.src);
                let img = range_of(ki, lo_k, hi_k, bx.img);
                let tgt = range_of(kt, lo_k, hi_k, bx.tgt);
                if src.0 == src.1 && img.0 == img.1 && tgt.0 == tgt.1 {
                    continue;
                }
                let anchor: [u32; 3] =
                    std::array::from_fn(|d| 2 * bx.anchor[d] + ((o >> d) & 1) as u32);
                let half = 0.5 * bx.half;
                let center: [f64; 3] = std::array::from_fn(|d| {
                    bx.center[d] + if (o >> d) & 1 == 1 { half } else { -half }
                });
                next.push(OctBox {
                    level: bx.level + 1,
                    anchor,
                    parent: b as u32,
                    children: [NONE; 8],
                    src,
                    img,
                    tgt,
                    center,
                    half,
                });
                let _ = o;
            }
        }
        if next.is_empty() {
            break;
        }
        let start = boxes.len();
        for (i, nb) in next.into_iter().enumerate() {
            let p = nb.parent as usize;
            boxes[p].children[nb.octant()] = (start + i) as u32;
            boxes.push(nb);
        }
        cur = start..boxes.len();
    }
    (boxes, level_start)
}

/// [`Octree::occupancy`] of a tree's boxes.
fn occupancy_of(boxes: &[OctBox]) -> f64 {
    let n = |b: &OctBox| (b.src.1 - b.src.0 + b.img.1 - b.img.0 + b.tgt.1 - b.tgt.0) as f64;
    let (mut sum, mut weight) = (0.0, 0.0);
    for b in boxes {
        let kids = || b.children.iter().filter(|&&c| c != NONE);
        let count = kids().count();
        if count == 0 || !kids().all(|&c| boxes[c as usize].is_leaf()) {
            continue;
        }
        sum += n(b) * count as f64;
        weight += n(b);
    }
    if weight > 0.0 {
        sum / weight
    } else {
        8.0
    }
}

/// [`Octree::build_resized`] takes the tree split at twice the leaf size when its modelled
/// cost is below this fraction of the first's.
pub const WIDER_LEAF_GAIN: f64 = 0.85;

/// Root widths [`Octree::build_resized`] tries, as multiples of the points' extent: `2^(k/6)`,
/// so that a level's leaf volumes step by `sqrt 2`, not 8x. With the thirds `2^(k/3)` alone
/// the wall Stokeslet + double layer on 1e5 cube points took 2.80-3.29 s at the widest
/// (441 boxes), with the sixths 2.36-2.38 s at `sqrt 2` (505 boxes; 2 threads, 6 digits).
pub const ROOT_WIDTHS: [f64; 6] = [
    1.0,
    1.122_462_048_309_373,
    1.259_921_049_894_873,
    std::f64::consts::SQRT_2,
    1.587_401_051_968_199_5,
    1.781_797_436_280_678_5,
];

/// [`Octree::build_resized`] tries the wider roots when the first tree's modelled cost exceeds
/// this many pairs a point (sources, images and targets). A candidate width costs a sort and
/// two trees: at 1e6 points the five widths took 0.38 s (free Stokeslet, 2 threads) and
/// 0.57 s with the wall's images, against evaluations of 11-12 and 25-27 s; from here the
/// search costs at most about 6% of one evaluation.
pub const WIDER_ROOT_MIN_COST: f64 = 5000.0;

impl Octree {
    /// Build the tree. `images` may be empty. Points must be finite.
    pub fn build(
        sources: &[[f64; 3]],
        images: &[[f64; 3]],
        targets: &[[f64; 3]],
        max_leaf: usize,
    ) -> Octree {
        Self::build_resized(sources, images, targets, max_leaf, |_| None, None)
    }

    /// [`Octree::build`] with the leaf size revised after a first subdivision: `resize` gets the
    /// occupancy of the boxes split at `max_leaf` ([`Octree::occupancy`]) and returns another
    /// leaf size to split at instead, or `None` to keep them.
    ///
    /// With a `cost` of an evaluation over a tree ([`TreeWork`]), other trees over the same
    /// points are built too and the cheapest kept. A leaf size is a threshold and the leaves'
    /// populations jump by up to 8x between levels, so which level the leaves land on depends
    /// on where the points fall (400 cells above the wall at order 5: 1445 boxes and 55k M2L
    /// pairs split at 250, 359 and 11k at 500, an evaluation 0.51 -> 0.31 s). The candidates:
    /// the tree split at twice the leaf size, and, when the first tree costs more than
    /// [`WIDER_ROOT_MIN_COST`] pairs a point, the root cube widened by the factors of
    /// [`ROOT_WIDTHS`] (leaves at both sizes), which puts the leaves between the levels of the
    /// natural root: on the uniform cube its two levels are 8x apart in leaf population, and
    /// the best leaf often lies between them. A candidate is kept only when its modelled cost
    /// is below [`WIDER_LEAF_GAIN`] of the first tree's (the model is right to about 10%).
    /// The root stays centred where it was, so a wall plan's wall (the mirror plane of its
    /// images) stays a box face.
    pub fn build_resized(
        sources: &[[f64; 3]],
        images: &[[f64; 3]],
        targets: &[[f64; 3]],
        max_leaf: usize,
        resize: impl Fn(f64) -> Option<usize>,
        cost: Option<&(dyn Fn(&TreeWork) -> f64 + Sync)>,
    ) -> Octree {
        let _span = tracing::info_span!("tree_build").entered();
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in sources.iter().chain(images).chain(targets) {
            for d in 0..3 {
                lo[d] = lo[d].min(p[d]);
                hi[d] = hi[d].max(p[d]);
            }
        }
        if !lo[0].is_finite() {
            lo = [0.0; 3];
            hi = [1.0; 3];
        }
        let mut width = (0..3).map(|d| hi[d] - lo[d]).fold(0.0f64, f64::max);
        if width <= 0.0 {
            width = 1.0;
        }
        // A small margin so no point sits on the upper faces.
        width *= 1.0 + 1e-9;
        let mid: [f64; 3] = std::array::from_fn(|d| 0.5 * (lo[d] + hi[d]));
        let sets = [sources, images, targets];
        let first = Sorted::new(sets, mid, width);
        let (boxes, level_start) = subdivide(first.keys(), mid, width, max_leaf);
        let occupancy = occupancy_of(&boxes);
        let resized = resize(occupancy);
        let leaf = resized.unwrap_or(max_leaf);
        let (boxes, level_start) = match resized {
            Some(m) => subdivide(first.keys(), mid, width, m),
            None => (boxes, level_start),
        };
        let tree = Octree::with_lists(boxes, level_start, &first);
        let Some(cost) = cost else {
            tracing::debug!(occupancy, max_leaf = leaf, "leaf size");
            return tree.with_perms(first);
        };
        let c1 = cost(&tree.work());
        let points = sets.iter().map(|s| s.len()).sum::<usize>().max(1);
        let widths = if c1 > WIDER_ROOT_MIN_COST * points as f64 {
            &ROOT_WIDTHS[..]
        } else {
            &ROOT_WIDTHS[..1]
        };
        // The candidates' costs, a root width at a time in parallel (each dropped once costed:
        // at 1e6 points a width's sorted sets and tree are about 0.1 GB), compared in a fixed
        // order; the one kept is built again.
        let costs: Vec<Vec<Candidate>> = widths
            .par_iter()
            .map(|&scale| {
                let sorted = (scale != 1.0).then(|| Sorted::new(sets, mid, width * scale));
                let s = sorted.as_ref().unwrap_or(&first);
                let mut out = Vec::new();
                for m in [leaf, 2 * leaf] {
                    if scale == 1.0 && m == leaf {
                        continue;
                    }
                    let (boxes, level_start) = subdivide(s.keys(), mid, s.width, m);
                    if scale == 1.0 && boxes.len() == tree.boxes.len() {
                        continue;
                    }
                    let t = Octree::with_lists(boxes, level_start, s);
                    out.push(Candidate {
                        cost: cost(&t.work()),
                        scale,
                        leaf: m,
                    });
                }
                out
            })
            .collect();
        let mut best: Option<Candidate> = None;
        for c in costs.into_iter().flatten() {
            if c.cost < WIDER_LEAF_GAIN * c1 && best.as_ref().is_none_or(|b| c.cost < b.cost) {
                best = Some(c);
            }
        }
        let Some(c) = best else {
            tracing::debug!(occupancy, max_leaf = leaf, cost = c1, "tree kept");
            return tree.with_perms(first);
        };
        tracing::debug!(
            occupancy,
            max_leaf = c.leaf,
            root_scale = c.scale,
            cost = c.cost,
            first_cost = c1,
            "tree replaced"
        );
        drop(tree);
        let s = if c.scale == 1.0 {
            first
        } else {
            Sorted::new(sets, mid, width * c.scale)
        };
        let (boxes, level_start) = subdivide(s.keys(), mid, s.width, c.leaf);
        Octree::with_lists(boxes, level_start, &s).with_perms(s)
    }

    /// A tree over boxes from [`subdivide`] with its interaction lists, no permutations yet.
    fn with_lists(boxes: Vec<OctBox>, level_start: Vec<usize>, s: &Sorted) -> Octree {
        let nb = boxes.len();
        let mut tree = Octree {
            boxes,
            level_start,
            // Moved into the tree that is kept ([`Octree::with_perms`]): the lists do not use
            // them.
            src_perm: Vec::new(),
            img_perm: Vec::new(),
            tgt_perm: Vec::new(),
            src_leaves: Vec::new(),
            tgt_leaves: Vec::new(),
            u: vec![Vec::new(); nb],
            v: vec![Vec::new(); nb],
            w: vec![Vec::new(); nb],
            x: vec![Vec::new(); nb],
            origin: s.origin,
            width: s.width,
        };
        tree.build_lists();
        tree
    }

    fn with_perms(mut self, s: Sorted) -> Octree {
        let [src, img, tgt] = s.perms;
        self.src_perm = src;
        self.img_perm = img;
        self.tgt_perm = tgt;
        self
    }

    /// Number of levels.
    pub fn levels(&self) -> usize {
        self.level_start.len() - 1
    }

    /// Mean number of occupied children of the boxes whose children are all leaves, weighted
    /// by their points (real, image and target): about 8 for points filling a volume, 4 on a
    /// surface, fewer for isolated clusters; 8 if no box was split.
    pub fn occupancy(&self) -> f64 {
        occupancy_of(&self.boxes)
    }

    /// The work the lists give an evaluation, counted (see [`TreeWork`]).
    pub fn work(&self) -> TreeWork {
        let n = |r: (usize, usize)| (r.1 - r.0) as u64;
        let mut w = TreeWork {
            boxes: self.boxes.len() as u64,
            ..TreeWork::default()
        };
        for (b, bx) in self.boxes.iter().enumerate() {
            let t = n(bx.tgt);
            w.u_entries += t * self.u[b].len() as u64;
            w.targets += if self.u[b].is_empty() { 0 } else { t };
            for &a in &self.u[b] {
                let ab = &self.boxes[a as usize];
                w.p2p_real += t * n(ab.src);
                w.p2p_image += t * n(ab.img);
            }
            w.v_pairs += self.v[b].len() as u64;
            w.m2p_targets += t * self.w[b].len() as u64;
            for &a in &self.x[b] {
                let ab = &self.boxes[a as usize];
                w.p2l_sources += n(ab.src) + n(ab.img);
            }
        }
        w
    }

    fn build_lists(&mut self) {
        let _span = tracing::info_span!("interaction_lists").entered();
        let nb = self.boxes.len();
        // Colleagues: same-level adjacent boxes (including the box itself).
        let mut coll: Vec<Vec<u32>> = vec![Vec::new(); nb];
        coll[0].push(0);
        for b in 1..nb {
            let p = self.boxes[b].parent as usize;
            let mut c = Vec::new();
            for &pc in &coll[p] {
                for &ch in &self.boxes[pc as usize].children {
                    if ch != NONE && adjacent(&self.boxes[ch as usize], &self.boxes[b]) {
                        c.push(ch);
                    }
                }
            }
            coll[b] = c;
        }
        for b in 0..nb {
            let bx = &self.boxes[b];
            if bx.is_leaf() {
                if bx.has_sources() {
                    self.src_leaves.push(b as u32);
                }
                if bx.has_targets() {
                    self.tgt_leaves.push(b as u32);
                }
            }
        }
        // V lists.
        for b in 1..nb {
            if !self.boxes[b].has_targets() {
                continue;
            }
            let p = self.boxes[b].parent as usize;
            let mut v = Vec::new();
            for &pc in &coll[p] {
                for &a in &self.boxes[pc as usize].children {
                    if a == NONE {
                        continue;
                    }
                    let ab = &self.boxes[a as usize];
                    if !ab.has_sources() || adjacent(ab, &self.boxes[b]) {
                        continue;
                    }
                    let k: [i64; 3] = std::array::from_fn(|d| {
                        ab.anchor[d] as i64 - self.boxes[b].anchor[d] as i64
                    });
                    v.push((a, offset_index(k)));
                }
            }
            self.v[b] = v;
        }
        // U (finer or same level) and W by descent from colleagues, for every leaf.
        let mut u_fine: Vec<Vec<u32>> = vec![Vec::new(); nb];
        let mut w: Vec<Vec<u32>> = vec![Vec::new(); nb];
        for b in 0..nb {
            if !self.boxes[b].is_leaf() {
                continue;
            }
            let mut stack: Vec<u32> = Vec::new();
            for &c in &coll[b] {
                if c as usize == b {
                    u_fine[b].push(c);
                    continue;
                }
                stack.push(c);
                while let Some(d) = stack.pop() {
                    let db = &self.boxes[d as usize];
                    if d != c && !adjacent(db, &self.boxes[b]) {
                        w[b].push(d);
                        continue;
                    }
                    if db.is_leaf() {
                        u_fine[b].push(d);
                    } else {
                        for &ch in db.children.iter().rev() {
                            if ch != NONE {
                                stack.push(ch);
                            }
                        }
                    }
                }
            }
        }
        // Symmetrise U (coarser adjacent leaves) and transpose W into X.
        let mut u_coarse: Vec<Vec<u32>> = vec![Vec::new(); nb];
        let mut x: Vec<Vec<u32>> = vec![Vec::new(); nb];
        for a in 0..nb {
            for &d in &u_fine[a] {
                if self.boxes[d as usize].level > self.boxes[a].level {
                    u_coarse[d as usize].push(a as u32);
                }
            }
            for &d in &w[a] {
                x[d as usize].push(a as u32);
            }
        }
        for b in 0..nb {
            let bx = &self.boxes[b];
            if !bx.has_targets() {
                continue;
            }
            if bx.is_leaf() {
                let mut u: Vec<u32> = u_fine[b]
                    .iter()
                    .chain(&u_coarse[b])
                    .copied()
                    .filter(|&a| self.boxes[a as usize].has_sources())
                    .collect();
                u.sort_unstable();
                self.u[b] = u;
                let mut ww: Vec<u32> = w[b]
                    .iter()
                    .copied()
                    .filter(|&a| self.boxes[a as usize].has_sources())
                    .collect();
                ww.sort_unstable();
                self.w[b] = ww;
            }
            let mut xx: Vec<u32> = x[b]
                .iter()
                .copied()
                .filter(|&a| self.boxes[a as usize].has_sources())
                .collect();
            xx.sort_unstable();
            self.x[b] = xx;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_rng::uniform as lcg;

    /// The occupancy tells a volume (about 8 children filled), a surface (about 4) and
    /// isolated clusters (fewer) apart, whatever the leaf size; the leaf scale follows.
    #[test]
    fn occupancy_tells_volumes_surfaces_and_clusters_apart() {
        let mut s = 11u64;
        let cube: Vec<[f64; 3]> = (0..20_000)
            .map(|_| [lcg(&mut s), lcg(&mut s), lcg(&mut s)])
            .collect();
        let sphere = |c: [f64; 3], r: f64, n: usize, s: &mut u64| -> Vec<[f64; 3]> {
            (0..n)
                .map(|_| {
                    let z = 2.0 * lcg(s) - 1.0;
                    let t = 2.0 * std::f64::consts::PI * lcg(s);
                    let q = (1.0 - z * z).sqrt();
                    [c[0] + r * q * t.cos(), c[1] + r * q * t.sin(), c[2] + r * z]
                })
                .collect()
        };
        let shell = sphere([0.5; 3], 0.5, 20_000, &mut s);
        // 100 small spheres of 100 points, far apart on a 10 x 10 grid.
        let clusters: Vec<[f64; 3]> = (0..100)
            .flat_map(|k| sphere([(k % 10) as f64, (k / 10) as f64, 0.5], 0.05, 100, &mut s))
            .collect();
        for leaf in [60, 200] {
            let v = Octree::build(&cube, &[], &cube, leaf).occupancy();
            let a = Octree::build(&shell, &[], &shell, leaf).occupancy();
            let c = Octree::build(&clusters, &[], &clusters, leaf).occupancy();
            assert!(v > 6.5, "cube, leaf {leaf}: {v}");
            assert!((2.8..5.6).contains(&a), "sphere surface, leaf {leaf}: {a}");
            assert!(c < a, "clusters, leaf {leaf}: {c} (surface {a})");
            assert!(crate::fmm::leaf_scale(v) < 1.1, "cube scale");
            assert!(crate::fmm::leaf_scale(a) > 1.3, "surface scale: {a}");
        }
        assert_eq!(crate::fmm::leaf_scale(8.0), 1.0);
        assert_eq!(crate::fmm::leaf_scale(0.5), 3.0);
        assert!((crate::fmm::leaf_scale(4.0) - 3f64.sqrt()).abs() < 1e-12);
    }

    /// Every (target leaf, source leaf) pair must be covered exactly once by the lists of the
    /// target leaf and its ancestors: U (leaf-leaf), V/X at some ancestor, W at the leaf.
    #[test]
    fn lists_cover_every_pair_once() {
        let mut s = 7u64;
        let mut pts = Vec::new();
        for i in 0..3000 {
            let r = if i % 2 == 0 { 0.05 } else { 1.0 };
            let p = [lcg(&mut s) * r, lcg(&mut s) * r, 0.01 + lcg(&mut s) * r];
            pts.push(p);
        }
        let img: Vec<[f64; 3]> = pts.iter().map(|p| [p[0], p[1], -p[2]]).collect();
        check_cover(&Octree::build(&pts, &[], &pts, 20));
        check_cover(&Octree::build(&pts, &img, &pts, 20));
        check_cover(&Octree::build(&pts[..1000], &img[1000..], &pts[500..], 7));
    }

    /// With a cost, the tree split at twice the leaf size is kept only when it costs less
    /// than `WIDER_LEAF_GAIN` of the first (it is then a coarser tree whose lists still cover
    /// every pair once), and the first tree is kept, whatever the cost, when twice the leaf
    /// size splits the same boxes.
    #[test]
    fn the_cheaper_of_two_leaf_sizes_is_kept() {
        let mut s = 5u64;
        let pts: Vec<[f64; 3]> = (0..3000)
            .map(|i| {
                let r = if i % 2 == 0 { 0.05 } else { 1.0 };
                [lcg(&mut s) * r, lcg(&mut s) * r, 0.01 + lcg(&mut s) * r]
            })
            .collect();
        let plain = Octree::build(&pts, &[], &pts, 10);
        let boxes = |w: &TreeWork| w.boxes as f64;
        let fewer = Octree::build_resized(&pts, &[], &pts, 10, |_| None, Some(&boxes));
        let wider = Octree::build(&pts, &[], &pts, 20);
        assert!(wider.boxes.len() < plain.boxes.len());
        assert_eq!(fewer.boxes.len(), wider.boxes.len());
        assert_eq!(fewer.work(), wider.work());
        check_cover(&fewer);
        // A cost that prefers more boxes, or one the wider tree beats by too little, keeps it.
        let more = |w: &TreeWork| -(w.boxes as f64);
        let kept = Octree::build_resized(&pts, &[], &pts, 10, |_| None, Some(&more));
        assert_eq!(kept.work(), plain.work());
        let (b1, b2) = (plain.boxes.len() as f64, wider.boxes.len() as f64);
        let gain = 0.5 * (1.0 + WIDER_LEAF_GAIN);
        let close = |w: &TreeWork| {
            if w.boxes as f64 == b2 {
                gain * b1
            } else {
                b1
            }
        };
        let kept = Octree::build_resized(&pts, &[], &pts, 10, |_| None, Some(&close));
        assert_eq!(kept.work(), plain.work());
        // One point per box at the bottom of a uniform grid: twice the leaf splits alike.
        let grid: Vec<[f64; 3]> = (0..512)
            .map(|i| {
                let c = |k: usize| (k as f64 + 0.5) / 8.0;
                [c(i % 8), c(i / 8 % 8), c(i / 64)]
            })
            .collect();
        let a = Octree::build(&grid, &[], &grid, 8);
        let b = Octree::build_resized(&grid, &[], &grid, 8, |_| None, Some(&boxes));
        assert_eq!(
            Octree::build(&grid, &[], &grid, 16).boxes.len(),
            a.boxes.len()
        );
        assert_eq!(a.work(), b.work());
    }

    /// Above [`WIDER_ROOT_MIN_COST`] a pair a point, the wider roots are candidates: the one
    /// the cost prefers is kept, centred where the natural root was (so the mirror plane of
    /// the images stays a box face), and its lists cover every pair once; below it the
    /// natural root is kept.
    #[test]
    fn a_wider_root_is_kept_when_the_model_prefers_it() {
        let mut s = 9u64;
        let pts: Vec<[f64; 3]> = (0..4000)
            .map(|_| [lcg(&mut s), lcg(&mut s), 0.01 + lcg(&mut s)])
            .collect();
        let img: Vec<[f64; 3]> = pts.iter().map(|p| [p[0], p[1], -p[2]]).collect();
        let natural = Octree::build(&pts, &img, &pts, 40);
        let mid = |t: &Octree| -> [f64; 3] { std::array::from_fn(|d| t.origin[d] + 0.5 * t.width) };
        // The tree at the second root width and the first leaf size, built directly.
        let sorted = Sorted::new(
            [&pts, &img, &pts],
            mid(&natural),
            natural.width * ROOT_WIDTHS[1],
        );
        let (boxes, _) = subdivide(sorted.keys(), mid(&natural), sorted.width, 40);
        let want = boxes.len() as f64;
        assert_ne!(want as usize, natural.boxes.len());
        let points = (3 * pts.len()) as f64;
        for (scale, wider) in [(10.0 * WIDER_ROOT_MIN_COST * points, true), (1.0, false)] {
            let cost = |w: &TreeWork| scale * (1.0 + (w.boxes as f64 - want).abs());
            let t = Octree::build_resized(&pts, &img, &pts, 40, |_| None, Some(&cost));
            let m = mid(&t);
            for d in 0..3 {
                assert!(
                    (m[d] - mid(&natural)[d]).abs() < 1e-12,
                    "centre moved: {m:?}"
                );
            }
            if !wider {
                assert_eq!(t.width, natural.width);
                continue;
            }
            assert!((t.width / natural.width - ROOT_WIDTHS[1]).abs() < 1e-12);
            assert_eq!(t.boxes.len() as f64, want);
            // No box holds both images and points above the wall.
            for b in &t.boxes {
                let below = b.img.1 > b.img.0;
                let above = b.src.1 > b.src.0 || b.tgt.1 > b.tgt.0;
                assert!(
                    !(below && above) || b.level == 0,
                    "box straddles the wall: {b:?}"
                );
            }
            check_cover(&t);
        }
    }

    fn check_cover(t: &Octree) {
        assert!(t.levels() > 4);
        let nb = t.boxes.len();
        // For each target leaf, count coverage of every source leaf.
        let is_anc = |a: usize, mut b: usize| loop {
            if a == b {
                return true;
            }
            if b == 0 {
                return false;
            }
            b = t.boxes[b].parent as usize;
        };
        for &tl in &t.tgt_leaves {
            let mut count = vec![0usize; nb];
            let mut anc = vec![tl as usize];
            while *anc.last().unwrap() != 0 {
                let p = t.boxes[*anc.last().unwrap()].parent as usize;
                anc.push(p);
            }
            for &sl in &t.src_leaves {
                let sl = sl as usize;
                for &a in &t.u[tl as usize] {
                    if a as usize == sl {
                        count[sl] += 1;
                    }
                }
                for &w in &t.w[tl as usize] {
                    if is_anc(w as usize, sl) {
                        count[sl] += 1;
                    }
                }
                for &b in &anc {
                    for &(v, _) in &t.v[b] {
                        if is_anc(v as usize, sl) {
                            count[sl] += 1;
                        }
                    }
                    for &x in &t.x[b] {
                        if x as usize == sl {
                            count[sl] += 1;
                        }
                    }
                }
                assert_eq!(count[sl], 1, "target leaf {tl} source leaf {sl}");
            }
        }
    }
}
