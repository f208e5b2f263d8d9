//! `rovctl identify`: fits the vehicle model to recordings of the vehicle that is actually in the water,
//! and writes a vehicle file (and a thruster file with the effectiveness) the daemon and the sim load.
//!
//! # Method: equation-error least squares, one DOF at a time
//! For each DOF i the body-frame equation of motion, with the couplings between DOFs neglected (the
//! excitation moves one DOF at a time while the others hold), reads
//!
//! ```text
//! η_g τ_i(t) = M_i ν̇_i + d_i ν_i + d_i² ν_i|ν_i| + c_i ρ_i(φ, θ)   (+ a payload's known terms, below)
//! ```
//!
//! τ_i is the wrench the T200 tables give at the recorded PWM and battery voltage, through a first-order
//! thruster lag and the thruster matrix B (at unit effectiveness), for the thruster group g that drives
//! DOF i (horizontal: surge, sway, yaw; vertical: heave, roll, pitch); η_g is that group's effectiveness.
//! ρ_i are the restoring regressors of Fossen's g(η): heave cos θ cos φ (c = W − B), roll cos θ sin φ and
//! pitch sin θ (c = z_g W − z_b B, the metacentric term), plus a constant trim moment in roll and pitch
//! (c = y_g W − y_b B, x_g W − x_b B). Velocities and attitude come from the recording; every column is
//! passed through the same zero-phase (forward-backward) Butterworth low-pass, so the equation still holds
//! exactly for the filtered signals, and ν̇ is the central difference of the filtered ν. Each DOF is then
//! an ordinary least-squares problem with a closed-form covariance σ² (XᵀX)⁻¹ and 95 % intervals.
//! Output-error (simulating and matching trajectories) was not chosen as the estimator: it needs an
//! iterative optimiser and starting values, and equation error is unbiased here because the recorded
//! velocities are nearly noise-free after the kinematic EKF and the filter. The held-out blocks are
//! simulated with the identified model (output error is the validation, not the estimator).
//!
//! # What is identifiable, and the scale
//! The equation is homogeneous: multiplying η_g, M_i, d_i, c_i by one factor fits the same data, so free
//! motion identifies only M_i/η_g, d_i/η_g, c_i/η_g. An absolute reference is needed, and the only absolute
//! forces under water are a known mass's inertia and weight. rovctl takes a **payload run**: the same
//! excitation flown again with a dense payload of known mass m_p (kg) and wet weight W_p (N) at the CO
//! (`--from-payload`, `--payload-kg`, `--payload-wet-weight-n`). In those rows surge/sway/heave carry the
//! payload's known force f_p (its inertia m_p ν̇_i and its wet weight's components); divided by η_g the
//! equation is τ_g = (1/η_g) f_p + (M_i/η_g) ν̇_i + …, an ordinary regression with the thrust as the observed
//! side whose coefficient on f_p is 1/η_g: η_h from surge and sway (inverse-variance mean), η_v from heave.
//! (Putting f_p alone on the observed side instead shrinks η towards zero: the equation error then sits in
//! the regressors.) Without a payload run
//! the effectiveness keeps the prior (the thruster file's) and is reported "not identifiable"; the other
//! parameters are then in units of that effectiveness. Roll, pitch and yaw use only the runs without the
//! payload (its inertia about those axes is not known).
//!
//! Rigid-body and added mass are not separable either (they multiply the same ν̇): the fit gives their sum
//! M_i, and the vehicle file splits it with the rigid-body mass from `--mass-kg` (weigh the vehicle in
//! air) or the prior file, and the prior's inertia for the rotations. W follows from the mass (W = m g),
//! B from the fitted W − B; z_g from the metacentric term with the prior's r_b, x_g and y_g from the trim.
//!
//! # Refusals
//! A DOF whose velocity hardly moved (below `min_excitation_fraction` of the plan's amplitude) or whose
//! parameters' 95 % half-width exceeds `max_relative_half_width` of the estimate is "not identifiable" and
//! keeps the prior. A fit that is confidently non-physical (M ≤ 0; damping or the metacentric term
//! negative with the interval excluding zero) is an error naming the parameter; nothing is written. The
//! vehicle file is checked by the same loader the daemon uses (`config::vehicle`) before it is written.
//!
//! # Assumptions
//! Still water (no current: ν_r = ν), a slack tether, no wall or bottom contact, the thruster lag of
//! `identify.toml`, couplings between DOFs small (one DOF excited at a time), diagonal M and D.
//!
//! Reference: T. I. Fossen, Handbook of Marine Craft Hydrodynamics and Motion Control (Wiley 2011), ch. 6–8
//! and §11 (B); L. Ljung, System Identification (Prentice Hall 1999), §7.3 (linear regression) and §16
//! (experiment design); least-squares identification of ROV models from one-DOF-at-a-time tests as in
//! Eidsvik & Schjølberg (2016) and Chin, Lau & Low (2006).

pub mod excite;
pub mod fit;
pub mod recording;
pub mod regress;
pub mod report;
mod signals;
mod tlog;

pub use fit::{identify, DofFit, FitInputs, Identified, Parameter, Payload, Status};
pub use recording::Recording;

/// One degree of freedom, in the model's order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Dof {
    Surge,
    Sway,
    Heave,
    Roll,
    Pitch,
    Yaw,
}

impl Dof {
    pub const ALL: [Dof; 6] = [
        Dof::Surge,
        Dof::Sway,
        Dof::Heave,
        Dof::Roll,
        Dof::Pitch,
        Dof::Yaw,
    ];
    pub const NAMES: [&'static str; 6] = ["surge", "sway", "heave", "roll", "pitch", "yaw"];

    /// Index into ν, τ and the vehicle file's vectors.
    pub fn index(self) -> usize {
        self as usize
    }

    pub fn name(self) -> &'static str {
        Self::NAMES[self.index()]
    }

    pub fn parse(text: &str) -> Option<Dof> {
        let t = text.trim().to_ascii_lowercase();
        Self::NAMES
            .iter()
            .position(|n| *n == t)
            .map(|i| Self::ALL[i])
    }

    /// The thruster group that drives this DOF.
    pub fn group(self) -> Group {
        match self {
            Dof::Surge | Dof::Sway | Dof::Yaw => Group::Horizontal,
            Dof::Heave | Dof::Roll | Dof::Pitch => Group::Vertical,
        }
    }

    /// Linear (surge, sway, heave) or angular.
    pub fn is_translation(self) -> bool {
        self.index() < 3
    }

    /// Name of the body velocity: `u v w p q r`.
    pub fn velocity_name(self) -> &'static str {
        ["u", "v", "w", "p", "q", "r"][self.index()]
    }
}

/// The two thruster groups of the Heavy: four vectored horizontals and four verticals.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Group {
    Horizontal,
    Vertical,
}

impl Group {
    pub fn name(self) -> &'static str {
        match self {
            Group::Horizontal => "horizontal",
            Group::Vertical => "vertical",
        }
    }

    /// A thruster belongs to the vertical group when its thrust is mostly along body z.
    pub fn of_direction(direction_z: f64) -> Group {
        if direction_z.abs() > std::f64::consts::FRAC_1_SQRT_2 {
            Group::Vertical
        } else {
            Group::Horizontal
        }
    }
}

/// Everything that can go wrong in `identify`; each names the DOF, message, parameter or field.
#[derive(Debug, thiserror::Error)]
pub enum IdentifyError {
    /// A recording lacks what a DOF needs.
    #[error("{dof}: {source_name} has no {message} ({why})")]
    Missing {
        dof: &'static str,
        source_name: String,
        message: String,
        why: String,
    },
    /// A recording could not be read or parsed.
    #[error("{source_name}: {message}")]
    Read {
        source_name: String,
        message: String,
    },
    /// A fit that would be physically impossible; never written out.
    #[error("{dof}: non-physical fit: {parameter} = {value:.4} (95 % interval [{lo:.4}, {hi:.4}]): {why}")]
    NonPhysical {
        dof: &'static str,
        parameter: String,
        value: f64,
        lo: f64,
        hi: f64,
        why: String,
    },
    /// An argument or a combination of inputs that cannot work.
    #[error("{field}: {message}")]
    Input { field: String, message: String },
    /// The identified vehicle failed the vehicle loader's checks.
    #[error("identified vehicle refused by the loader: {0}")]
    Vehicle(#[from] crate::config::ConfigError),
}
