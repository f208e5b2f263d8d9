//! One step of ẋ = f(x, τ) with τ and the environment held over the step (explicit Euler or classical
//! RK4, the design note's eq. 19), and the exact Jacobians of that discrete map.
//!
//! The discrete Jacobians are the chain rule through the stages, not a re-linearisation: for RK4 with
//! stage points x₁ = x, x₂ = x + h/2 k₁, x₃ = x + h/2 k₂, x₄ = x + h k₃ and Fᵢ = ∂f/∂x(xᵢ), G = ∂f/∂τ,
//!
//! ```text
//! ∂k₁ = F₁,            ∂k₂ = F₂ (I + h/2 ∂k₁),   ∂k₃ = F₃ (I + h/2 ∂k₂),   ∂k₄ = F₄ (I + h ∂k₃)
//! ∂k₁/∂τ = G,          ∂kᵢ/∂τ = Fᵢ c ∂kᵢ₋₁/∂τ + G  (c = h/2, h/2, h)
//! A = I + h/6 (∂k₁ + 2∂k₂ + 2∂k₃ + ∂k₄),  B likewise.
//! ```
//!
//! so A and B are the derivatives of exactly the x⁺ that [`Vehicle::step`] returns.

use nalgebra::Vector6;

use super::{Environment, Integrator, Matrix12, Matrix12x6, State, Vehicle};

impl Vehicle {
    /// One step of length `dt_s` (> 0) with τ and `env` held constant over the step.
    pub fn step(
        &self,
        x: &State,
        tau: &Vector6<f64>,
        env: &Environment,
        dt_s: f64,
        method: Integrator,
    ) -> State {
        let h = dt_s;
        match method {
            Integrator::Euler => x + self.xdot(x, tau, env) * h,
            Integrator::Rk4 => {
                let k1 = self.xdot(x, tau, env);
                let k2 = self.xdot(&(x + k1 * (0.5 * h)), tau, env);
                let k3 = self.xdot(&(x + k2 * (0.5 * h)), tau, env);
                let k4 = self.xdot(&(x + k3 * h), tau, env);
                x + (k1 + (k2 + k3) * 2.0 + k4) * (h / 6.0)
            }
        }
    }

    /// Jacobians of the discrete map x⁺ = step(x, τ): (A = ∂x⁺/∂x, B = ∂x⁺/∂τ), exact for the chosen
    /// integrator (chain rule through the RK4 stages).
    pub fn discrete_jacobians(
        &self,
        x: &State,
        tau: &Vector6<f64>,
        env: &Environment,
        dt_s: f64,
        method: Integrator,
    ) -> (Matrix12, Matrix12x6) {
        let (_, a, b) = self.step_with_jacobians(x, tau, env, dt_s, method);
        (a, b)
    }

    /// x⁺ = step(x, τ) together with its exact Jacobians (A, B), sharing the stage evaluations. This is
    /// what a linearising MPC wants every cycle along its nominal trajectory.
    pub fn step_with_jacobians(
        &self,
        x: &State,
        tau: &Vector6<f64>,
        env: &Environment,
        dt_s: f64,
        method: Integrator,
    ) -> (State, Matrix12, Matrix12x6) {
        let h = dt_s;
        let eye = Matrix12::identity();
        let g = self.input_jacobian();
        match method {
            Integrator::Euler => {
                let k1 = self.xdot(x, tau, env);
                let f1 = self.state_jacobian(x, env);
                (x + k1 * h, eye + f1 * h, g * h)
            }
            Integrator::Rk4 => {
                let k1 = self.xdot(x, tau, env);
                let f1 = self.state_jacobian(x, env);
                let dk1 = f1;
                let dk1_u = g;

                let x2 = x + k1 * (0.5 * h);
                let k2 = self.xdot(&x2, tau, env);
                let f2 = self.state_jacobian(&x2, env);
                let dk2 = f2 + f2 * dk1 * (0.5 * h);
                let dk2_u = f2 * dk1_u * (0.5 * h) + g;

                let x3 = x + k2 * (0.5 * h);
                let k3 = self.xdot(&x3, tau, env);
                let f3 = self.state_jacobian(&x3, env);
                let dk3 = f3 + f3 * dk2 * (0.5 * h);
                let dk3_u = f3 * dk2_u * (0.5 * h) + g;

                let x4 = x + k3 * h;
                let k4 = self.xdot(&x4, tau, env);
                let f4 = self.state_jacobian(&x4, env);
                let dk4 = f4 + f4 * dk3 * h;
                let dk4_u = f4 * dk3_u * h + g;

                let c = h / 6.0;
                let x_next = x + (k1 + (k2 + k3) * 2.0 + k4) * c;
                let a = eye + (dk1 + (dk2 + dk3) * 2.0 + dk4) * c;
                let b = (dk1_u + (dk2_u + dk3_u) * 2.0 + dk4_u) * c;
                (x_next, a, b)
            }
        }
    }
}
