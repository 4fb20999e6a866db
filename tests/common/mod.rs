//! Helpers shared by the command-line tests.

use std::process::Command;

/// An empty folder of the system's temp dir for one test (`leuko-<test>-<pid>-<name>`),
/// removed first if a previous run left it.
#[allow(dead_code)]
pub fn fresh_dir(test: &str, name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("leuko-{test}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Run the `leuko` binary: (exit code, stdout, stderr).
pub fn leuko(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_leuko"))
        .args(args)
        .output()
        .expect("run leuko");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Two cells rolling on bonds in the regime where bonds form and break (one random stream per
/// cell), one rigid and one elastic, so the mobility map couples them and carries a traction
/// part: the adhesive scene of the determinism and resume tests.
#[allow(dead_code)]
pub const ADHESIVE_PAIR: &str = r#"
name = "adhesive pair"
seed = 11
[flow]
viscosity_pa_s = 1.0e-3
shear_rate_per_s = 100.0
[numerics]
mesh_level = 8
[forces]
[adhesion]
k_r0_per_s = 1.0
r0_nm = 0.01
k_f0_per_s = 3650.0
[time]
duration_s = 0.01
output_interval_s = 0.001
[[cells]]
radius_um = 5.0
center_um = [0.0, 0.0, 5.225]
[[cells]]
radius_um = 5.0
center_um = [-14.0, 0.0, 5.225]
shear_modulus_pa = 508.0
"#;
