"""Baseline methods that produce correspondences without an atlas: nrICP and CC."""
