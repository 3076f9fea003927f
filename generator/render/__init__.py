"""Renderer adapters. Each imports its engine; nothing else in `generator` does."""
