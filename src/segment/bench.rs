//! Segmentation benchmark runner: synthesise a 2048 x 2048 16-bit culture,
//! time `segment` on it and, when given, a peer command run on the same image
//! in the same process run, and report both with their ratio and F1 scores.
