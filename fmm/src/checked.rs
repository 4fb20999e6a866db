//! An FMM whose order is checked on its own points: [`CheckedFmm`].
//!
//! [`order_for_digits`] is calibrated on hard point sets (a uniform cube touching the wall,
//! spheres 0.2 radii above it), where the wall's image far field cancels most of the real one.
//! On a dilute suspension the same order is several digits better than asked (order 9 gives
//! 1.7e-7 for 4 digits on 200 cells), and each order above what is needed costs about 20% more
//! time per evaluation. `CheckedFmm` starts [`orders_below`] orders lower and, at its first
//! evaluation with a non-zero result, compares a fixed sample of targets with the direct sum
//! of the same density: while the relative L2 difference exceeds half of `10^-digits`, it plans
//! again one order higher and re-evaluates. The table's order is accepted unchecked.
//!
//! The choice depends only on the points and the first density, so it is deterministic (and
//! independent of the thread count, as the evaluations are).
//!
//! [`CheckedFmm::evaluate_to`] serves products that need fewer digits (the late products of an
//! inexact Krylov solve): for `d` of the `D` digits asked it tries the checked order minus
//! `D - d` (or a lower order already accepted for more digits), checked the same way against
//! `d` digits and climbing if needed. Plans are kept by order, so digits that settle on the
//! same order share one.

use crate::direct::direct_with_target_normals;
use crate::fmm::{order_for_digits, Fmm, FmmError, FmmOptions, KernelKind};
use std::sync::Mutex;

/// How many orders below the table the first plan starts: where the check settled on dilute
/// and hard point sets (`fmm/tests/checked.rs`: 1-3 below for the velocity kernels, 1-2 for
/// the traction, whose table has less margin), so that it rarely climbs.
pub fn orders_below(kind: KernelKind) -> usize {
    match kind {
        KernelKind::StokesletTraction => 2,
        _ => 3,
    }
}
/// Targets compared with the direct sum.
pub const SAMPLE: usize = 256;
/// Lowest order tried.
const MIN_ORDER: usize = 3;

struct Plan {
    fmm: Fmm,
    checked: bool,
}

/// An FMM plan for fixed points whose order is verified against the direct sum at the first
/// evaluation (see the module docs). `opts.order`, if set, is used as is and never checked.
pub struct CheckedFmm {
    kind: KernelKind,
    opts: FmmOptions,
    table_order: usize,
    sources: Vec<[f64; 3]>,
    normals: Option<Vec<[f64; 3]>>,
    targets: Option<Vec<[f64; 3]>>,
    target_normals: Option<Vec<[f64; 3]>>,
    plan: Mutex<Plan>,
    /// Plans for fewer digits than asked (built at first use).
    relaxed: Mutex<Relaxed>,
}

/// The lower-order plans of [`CheckedFmm::evaluate_to`].
#[derive(Default)]
struct Relaxed {
    /// By order: the plan and the most digits its check has passed.
    plans: Vec<Option<(Fmm, u32)>>,
    /// By digits: the accepted order.
    choice: Vec<Option<usize>>,
}

impl CheckedFmm {
    /// Plan at the starting order; arguments as [`Fmm::with_target_normals`] (target normals
    /// only for the kinds that need them).
    pub fn new(
        kind: KernelKind,
        sources: &[[f64; 3]],
        normals: Option<&[[f64; 3]]>,
        targets: Option<&[[f64; 3]]>,
        target_normals: Option<&[[f64; 3]]>,
        opts: &FmmOptions,
    ) -> Result<CheckedFmm, FmmError> {
        Self::starting_at(kind, sources, normals, targets, target_normals, opts, None)
    }

    /// [`CheckedFmm::new`] starting the check at `start` (if given; at most the table's order)
    /// instead of [`orders_below`] the table: the order accepted on a nearby geometry (the
    /// previous time step's), so that a run does not climb again at every step. It is checked
    /// all the same.
    pub fn starting_at(
        kind: KernelKind,
        sources: &[[f64; 3]],
        normals: Option<&[[f64; 3]]>,
        targets: Option<&[[f64; 3]]>,
        target_normals: Option<&[[f64; 3]]>,
        opts: &FmmOptions,
        start: Option<usize>,
    ) -> Result<CheckedFmm, FmmError> {
        let table_order = order_for_digits(kind, opts.digits, opts.wall);
        let fixed = opts.order.is_some();
        let first = opts.order.unwrap_or_else(|| {
            start
                .map_or_else(
                    || table_order.saturating_sub(orders_below(kind)),
                    |s| s.min(table_order),
                )
                .max(MIN_ORDER)
        });
        let plan_opts = FmmOptions {
            order: Some(first),
            ..*opts
        };
        let fmm = Fmm::build(kind, sources, normals, targets, target_normals, &plan_opts)?;
        Ok(CheckedFmm {
            kind,
            opts: *opts,
            table_order,
            sources: sources.to_vec(),
            normals: normals.map(<[_]>::to_vec),
            targets: targets.map(<[_]>::to_vec),
            target_normals: target_normals.map(<[_]>::to_vec),
            plan: Mutex::new(Plan {
                fmm,
                checked: fixed || first >= table_order,
            }),
            relaxed: Mutex::new(Relaxed::default()),
        })
    }

    /// The requested digits.
    pub fn digits(&self) -> u32 {
        self.opts.digits
    }

    /// The order of the plan for `digits` relaxed digits, once [`CheckedFmm::evaluate_to`] has
    /// built one.
    pub fn relaxed_order(&self, digits: u32) -> Option<usize> {
        let relaxed = self.relaxed.lock().unwrap_or_else(|e| e.into_inner());
        *relaxed.choice.get(digits as usize)?
    }

    /// The order in use (after the check, the accepted one).
    pub fn order(&self) -> usize {
        self.lock().fmm.order()
    }

    /// Whether the order has been checked (or needs no check).
    pub fn checked(&self) -> bool {
        self.lock().checked
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Plan> {
        // A panic inside an evaluation leaves the plan itself intact.
        self.plan.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// [`Fmm::evaluate`], raising the order first if the check fails.
    pub fn evaluate(&self, density: &[f64]) -> Vec<f64> {
        let mut plan = self.lock();
        self.evaluate_checked(&mut plan, density)
    }

    /// [`CheckedFmm::evaluate`] to `digits` only (at most the plan's digits): a lower order,
    /// planned and checked for these digits at the first such call (see the module docs).
    /// Until the main plan's order is checked, and with a fixed order, this is `evaluate`.
    pub fn evaluate_to(&self, density: &[f64], digits: u32) -> Vec<f64> {
        let full = self.opts.digits;
        if digits >= full || self.opts.order.is_some() {
            return self.evaluate(density);
        }
        let base = {
            let plan = self.lock();
            if !plan.checked {
                drop(plan);
                return self.evaluate(density);
            }
            plan.fmm.order()
        };
        let digits = digits.max(1);
        let mut relaxed = self.relaxed.lock().unwrap_or_else(|e| e.into_inner());
        let r = &mut *relaxed;
        if r.choice.len() <= full as usize {
            r.choice.resize(full as usize + 1, None);
            r.plans.resize_with(base, || None);
        }
        let lower = r.choice[digits as usize + 1..]
            .iter()
            .flatten()
            .min()
            .copied();
        let mut order = match r.choice[digits as usize] {
            Some(o) => o,
            None => (base + digits as usize)
                .saturating_sub(full as usize)
                .max(MIN_ORDER)
                .min(lower.unwrap_or(usize::MAX)),
        };
        loop {
            if order >= base {
                r.choice[digits as usize] = Some(base);
                drop(relaxed);
                return self.evaluate(density);
            }
            let (fmm, passed) = r.plans[order].get_or_insert_with(|| (self.plan_at(order), 0));
            let u = fmm.evaluate(density);
            if *passed >= digits {
                r.choice[digits as usize] = Some(order);
                return u;
            }
            match self.meets(density, &u, order, digits) {
                None => return u, // nothing to compare: check at the next call
                Some(true) => {
                    *passed = digits;
                    r.choice[digits as usize] = Some(order);
                    return u;
                }
                Some(false) => order += 1,
            }
        }
    }

    fn plan_at(&self, order: usize) -> Fmm {
        let opts = FmmOptions {
            order: Some(order),
            ..self.opts
        };
        Fmm::build(
            self.kind,
            &self.sources,
            self.normals.as_deref(),
            self.targets.as_deref(),
            self.target_normals.as_deref(),
            &opts,
        )
        .expect("the same points planned before")
    }

    /// Whether `u`, from the plan of `order`, meets `digits` against the direct sum on the
    /// sample targets (relative L2 difference at most half of `10^-digits`); `None` if the
    /// direct sum is zero there (nothing to compare).
    fn meets(&self, density: &[f64], u: &[f64], order: usize, digits: u32) -> Option<bool> {
        let (err, scale) = self.sample_error(density, u);
        if scale == 0.0 {
            return None;
        }
        let target = 0.5 * 10f64.powi(-(digits as i32));
        tracing::debug!(
            kernel = self.kind.name(),
            order,
            digits,
            error = err,
            target,
            "FMM order check"
        );
        Some(err <= target)
    }

    /// Evaluate the main plan; until it is checked, compare with the direct sum and climb one
    /// order at a time while it misses the digits (no check from the table's order on).
    fn evaluate_checked(&self, plan: &mut Plan, density: &[f64]) -> Vec<f64> {
        loop {
            let u = plan.fmm.evaluate(density);
            if plan.checked {
                return u;
            }
            let order = plan.fmm.order();
            match self.meets(density, &u, order, self.opts.digits) {
                None => return u, // nothing to compare: check at the next evaluation
                Some(true) => {
                    plan.checked = true;
                    return u;
                }
                Some(false) => {
                    plan.fmm = self.plan_at(order + 1);
                    plan.checked = order + 1 >= self.table_order;
                }
            }
        }
    }

    /// Relative L2 difference between `u` and the direct sum on the sample targets, and the
    /// direct sum's norm there.
    fn sample_error(&self, density: &[f64], u: &[f64]) -> (f64, f64) {
        let targets = self.targets.as_deref().unwrap_or(&self.sources);
        let n = targets.len();
        let stride = n.div_ceil(SAMPLE).max(1);
        let pick: Vec<usize> = (0..n).step_by(stride).collect();
        let t: Vec<[f64; 3]> = pick.iter().map(|&i| targets[i]).collect();
        let tn: Option<Vec<[f64; 3]>> = self
            .target_normals
            .as_ref()
            .map(|tn| pick.iter().map(|&i| tn[i]).collect());
        let d = direct_with_target_normals(
            self.kind,
            self.opts.wall,
            &self.sources,
            self.normals.as_deref(),
            Some(&t),
            tn.as_deref(),
            density,
        );
        let td = self.kind.target_dim();
        let (mut num, mut den) = (0.0, 0.0);
        for (k, &i) in pick.iter().enumerate() {
            for c in 0..td {
                let (a, b) = (u[i * td + c], d[k * td + c]);
                num += (a - b) * (a - b);
                den += b * b;
            }
        }
        if den == 0.0 {
            return (0.0, 0.0);
        }
        ((num / den).sqrt(), den.sqrt())
    }
}
