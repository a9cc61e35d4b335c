//! (placeholder: owned by the synth work; replaced when it lands)
