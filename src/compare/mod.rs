//! (placeholder: owned by the compare work; replaced when it lands)
