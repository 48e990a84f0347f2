# The style's checks before each commit: `pre-commit install` once, in the venv with the lint
# extra (pip install -c .ci/constraints.txt -e '.[lint]'). Local hooks, language: system: they
# run the ruff and mypy of that venv, the versions .ci/constraints.txt pins and .ci/run uses,
# and fetch nothing. Settings: pyproject.toml ([tool.ruff], [tool.mypy]).
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format --check
        entry: ruff format --check --force-exclude
        language: system
        types_or: [python, pyi]
      - id: mypy
        name: mypy
        # the whole configured tree ([tool.mypy] files), not the staged files one by one:
        # a change in one module can break the types of another
        entry: mypy
        language: system
        types_or: [python, pyi]
        pass_filenames: false
