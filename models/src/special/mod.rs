//! Special functions written from published series and continued fractions (no GPL code),
//! each with its derivative so dual numbers pass through via [`crate::scalar::Real::chain`].

pub mod expint;
pub mod fastmath;
pub mod marcum;
