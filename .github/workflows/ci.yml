name: ci
on:
  push:
  pull_request:
jobs:
  test:
    runs-on: ubuntu-latest
    timeout-minutes: 90
    env:
      # requirements.lock pins the CPU build of torch: its wheel lives on PyTorch's own index.
      PIP_EXTRA_INDEX_URL: https://download.pytorch.org/whl/cpu
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: Fresh venv, locked install, tests, checkpoint re-verification (.ci/run)
        run: bash .ci/run
      - name: Lint
        run: .venv-ci/bin/ruff check .
