# The checks .ci/run makes, before each commit: `pre-commit install` once, or
# `.venv/bin/pre-commit run --all-files` by hand. Local hooks (hook repositories cannot be fetched
# here) running the tools of the project's venv: `.venv/bin/pip install -e '.[dev]'` installs them.
# Configuration lives in pyproject.toml ([tool.ruff], [tool.mypy], [tool.importlinter]).
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check (lint)
        entry: .venv/bin/ruff check
        language: system
        types_or: [python, pyi]
        files: ^(src|tests|scripts)/
      - id: ruff-format
        name: ruff format --check (run `.venv/bin/ruff format` to fix)
        entry: .venv/bin/ruff format --check
        language: system
        types_or: [python, pyi]
        files: ^(src|tests|scripts)/
      - id: mypy
        name: mypy (src/quadfl)
        entry: .venv/bin/mypy
        language: system
        pass_filenames: false
        files: ^(src/.*\.pyi?|pyproject\.toml)$
      - id: lint-imports
        name: lint-imports (the layers contract)
        entry: .venv/bin/lint-imports
        language: system
        pass_filenames: false
        files: ^(src/.*\.py|pyproject\.toml)$
