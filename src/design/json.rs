//! Serde helpers: matrices as arrays of rows (the `holdfast design --json` convention).

use nalgebra::DMatrix;
use serde::Serializer;
use serde::ser::SerializeSeq;

/// Serializes a matrix as an array of rows.
pub fn mat<S: Serializer>(m: &DMatrix<f64>, s: S) -> Result<S::Ok, S::Error> {
    let mut seq = s.serialize_seq(Some(m.nrows()))?;
    for r in 0..m.nrows() {
        let row: Vec<f64> = m.row(r).iter().copied().collect();
        seq.serialize_element(&row)?;
    }
    seq.end()
}

/// Serializes a vector as an array.
pub fn vector<S: Serializer>(v: &nalgebra::DVector<f64>, s: S) -> Result<S::Ok, S::Error> {
    s.collect_seq(v.iter())
}
