//! Movement primitives for mimic, on nalgebra: dynamic movement primitives ([`dmp`]), probabilistic
//! movement primitives ([`promp`]) and their mixtures for multi-modal demonstrations
//! ([`mixture`]), the ProMP as a stochastic feedback controller ([`control`]), and the LASA
//! handwriting dataset they are benchmarked on ([`lasa`], read through [`mat`]).
#![warn(missing_docs)]

pub mod control;
pub mod dmp;
pub mod lasa;
pub mod mat;
pub mod mixture;
pub mod policy;
pub mod promp;
