"""The Memory Repository service: past scenes as vectors, retrieved by cosine similarity."""
