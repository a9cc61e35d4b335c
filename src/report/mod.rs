//! (placeholder: owned by the report work; replaced when it lands)
