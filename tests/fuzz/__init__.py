"""Coverage-guided fuzz targets (atheris) and their seed corpora, kept in the repository."""
