//! TODO(estimator): filled by its issue work.
