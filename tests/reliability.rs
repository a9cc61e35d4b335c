//! Integration tests: reliability (filled by its issue).
