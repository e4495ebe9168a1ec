# CI for the project's users on GitHub: the same suite, with a native vcan0 from the runner's kernel modules.
name: ci
on: [push, pull_request]
jobs:
  test:
    runs-on: ubuntu-latest
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: vcan0 and can-utils
        run: |
          sudo apt-get update
          sudo apt-get install -y "linux-modules-extra-$(uname -r)" can-utils
          sudo modprobe vcan
          sudo ip link add dev vcan0 type vcan
          sudo ip link set up vcan0
      - name: the wheel, installed outside the repo
        run: bash .ci/wheel-check
      - name: tests (the README's test command; the vcan system tests run natively)
        run: python3 -m venv .venv && .venv/bin/pip install -q -e '.[test]' && .venv/bin/python -m pytest -q
