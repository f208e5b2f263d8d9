//! MPC cycle-time benchmark and QP export (`rovctl bench mpc`). (Being written.)
