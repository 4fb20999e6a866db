//! A progress bar for `leuko run` (simulated time, steps, step size, ETA). indicatif hides it
//! when stderr is not a terminal, so CI logs and pipes stay clean.

use crate::simulation::{Observer, StepReport};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

pub struct Progress {
    bar: ProgressBar,
    duration_s: f64,
}

impl Progress {
    /// `hidden` forces no output (`--quiet`).
    pub fn new(duration_s: f64, hidden: bool) -> Progress {
        let bar = ProgressBar::with_draw_target(
            Some(1000),
            if hidden {
                ProgressDrawTarget::hidden()
            } else {
                ProgressDrawTarget::stderr()
            },
        );
        bar.set_style(
            ProgressStyle::with_template(
                "{elapsed_precise} [{bar:30}] {percent:>3}% {msg} ETA {eta}",
            )
            .expect("static template")
            .progress_chars("=> "),
        );
        Progress { bar, duration_s }
    }

    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

impl Observer for Progress {
    fn observe(&mut self, r: &StepReport) {
        self.bar
            .set_position(((r.time_s / self.duration_s).clamp(0.0, 1.0) * 1000.0) as u64);
        self.bar.set_message(format!(
            "t = {:.3e} s, step {}, dt = {:.2e} s",
            r.time_s, r.step, r.dt_s
        ));
    }
}
