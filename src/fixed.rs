//! Fixed-size views for the per-sample kernels: a layout holds each of the six DOFs at most
//! once, so every per-sample loop can be instantiated for n = 1..=6 (`by_dofs!`) and run on
//! arrays whose lengths the compiler knows (unrolled, no bounds checks). Matrices are
//! nalgebra's column-major storage seen as an array of columns.

/// Runs `$f::<n, 2n>` for n = 1..=6 (a [`DofLayout`](crate::control::frame::DofLayout)
/// holds each of the six DOFs at most once), so every loop has a fixed length.
macro_rules! by_dofs {
    ($n:expr, $f:ident($($arg:expr),*)) => {
        match $n {
            1 => $f::<1, 2>($($arg),*),
            2 => $f::<2, 4>($($arg),*),
            3 => $f::<3, 6>($($arg),*),
            4 => $f::<4, 8>($($arg),*),
            5 => $f::<5, 10>($($arg),*),
            6 => $f::<6, 12>($($arg),*),
            n => unreachable!("{n} DOFs: a DofLayout holds at most six"),
        }
    };
}
pub(crate) use by_dofs;

/// A column-major R x C buffer as its columns.
pub(crate) fn cols<const R: usize, const C: usize>(a: &[f64]) -> &[[f64; R]; C] {
    <&[[f64; R]; C]>::try_from(a.as_chunks::<R>().0).expect("buffer sized at construction")
}

/// [`cols`], mutable.
pub(crate) fn cols_mut<const R: usize, const C: usize>(a: &mut [f64]) -> &mut [[f64; R]; C] {
    <&mut [[f64; R]; C]>::try_from(a.as_chunks_mut::<R>().0).expect("buffer sized at construction")
}

/// A slice of length L as an array (the length checked once, by the caller's construction).
pub(crate) fn arr<const L: usize>(a: &[f64]) -> &[f64; L] {
    a.try_into().expect("buffer sized at construction")
}

/// [`arr`], mutable.
pub(crate) fn arr_mut<const L: usize>(a: &mut [f64]) -> &mut [f64; L] {
    a.try_into().expect("buffer sized at construction")
}
