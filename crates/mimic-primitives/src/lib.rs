//! Movement primitives for mimic (DMP and ProMP on nalgebra). Nothing here yet: the crate is in
//! the workspace so its place in the layout is fixed; the primitives land with their issue.
#![warn(missing_docs)]
