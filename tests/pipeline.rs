//! Integration tests: pipeline (filled by its issue).
