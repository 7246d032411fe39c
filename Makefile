# mcstudy: `make report` and `make test` are all a newcomer needs.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
SCENARIO ?= scenarios/paper.toml
JOBS ?= 2

.PHONY: venv test test-heavy test-slow test-portable report bench mutate clean

# pytest's rewritten test modules and Python's bytecode are cached in __pycache__ even
# where the environment says not to write bytecode: every test process (two workers and
# the command lines they start) would otherwise compile them again.
test test-heavy test-slow test-portable: export PYTHONDONTWRITEBYTECODE =

venv: $(STAMP)

# Re-installs only when the dependency pins or the package metadata change; then compiles
# the numba kernels once (mcstudy/cli/warmup.py; seconds when they are cached already).
$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade -c constraints.txt pip setuptools
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[test]'
	$(BIN)/python -m mcstudy.cli.warmup
	touch $(STAMP)

# The fast tier (at most 90 s on 2 cores), then the CI consistency gate.
test: venv
	$(BIN)/python -m pytest
	$(BIN)/mcstudy check scenarios/ci-consistency.toml --jobs 2

# The heavy tier (tests/conftest.py HEAVY: whole reports, the examples, the manual's
# build, killed and resumed processes, a Dask cluster); CI runs it after `make test`.
test-heavy: venv
	$(BIN)/python -m pytest -m heavy

# Includes the long fuzz profile (tests/test_fuzz.py: 10,000 scenario documents and 1,000
# command lines; FUZZ_LONG_EXAMPLES and FUZZ_LONG_CLI_EXAMPLES change the counts).
test-slow: venv
	$(BIN)/python -m pytest -m slow

# The numerical tests once more with every number of a scenario (files and the tests'
# fixtures) moved by 4 units in the last place (MCSTUDY_PERTURB_ULPS, mcstudy/io/scenario.py):
# a stand-in for another machine's round-off; a result that holds only for the last bits of
# its inputs fails here. The two deselected tests read no scenario (the same run as in test).
PORTABLE_TESTS := golden kernels flight covariance observability consistency gate kalman \
	truth estimators sweep mismatch
test-portable: venv
	MCSTUDY_PERTURB_ULPS=4 $(BIN)/python -m pytest -m "not slow" $(PORTABLE_TESTS:%=tests/test_%.py) \
		--deselect tests/test_mismatch.py::test_predicted_anees_interval_is_exact_in_its_two_limits \
		--deselect tests/test_golden.py::test_the_contract_catches_a_changed_number

# The whole study of one scenario into reports/<name>/index.html (cached: a rerun on an
# unchanged tree takes seconds).
report: venv
	$(BIN)/mcstudy report $(SCENARIO) --jobs $(JOBS)

bench: venv
	$(BIN)/python -m mcstudy.bench

# The manual (docs/, mkdocs.yml) into site/; open site/index.html.
.PHONY: docs
docs: venv
	$(BIN)/mkdocs build --strict --site-dir site
# Mutation testing of the statistical core ([tool.mutmut] in pyproject.toml; slow: about
# 5500 mutants, at some 30 a minute per worker: hours), then of the compiled kernels,
# which mutmut skips (the one-line mutants of tests/mutants/kernels.py, on a copy of the
# tree; about an hour). Prints the kill rates per module; survivors:
# docs/theory/verdicts.md.
mutate: venv
	rm -rf mutants
	$(BIN)/python -m tests.mutants.scope | xargs -d '\n' $(BIN)/mutmut run --max-children 2 || true
	$(BIN)/mutmut results --all true > mutants/results.txt || true
	$(BIN)/python -m tests.mutants.mutmut_table mutants/results.txt
	$(BIN)/python -m tests.mutants.kernels --json mutants/kernels.json

clean:
	rm -rf $(VENV) reports/*/ .pytest_cache .hypothesis
