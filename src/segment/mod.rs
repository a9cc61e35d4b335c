//! (placeholder: owned by the segment work; replaced when it lands)
