//! Integration tests: segment (filled by its issue).
