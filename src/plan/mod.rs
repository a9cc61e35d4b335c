//! (placeholder: owned by the plan work; replaced when it lands)
