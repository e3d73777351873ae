# Bootstrap, run and test. Nothing needs installing by hand: the first target
# that needs Python creates .venv from requirements.lock.
#
#   make run [ARGS="..."]         the main job: the ROS 2 graph live, 10 s feedback on, 10 s off
#                                 (platform_bringup), out/run.rrd and out/run_summary.json
#   make figures [ARGS="..."]     the seed's Figures 6, 7 and 10 offline (platform_apps.experiments)
#   make test [PYTEST_ARGS="..."] run the test suite
#   make bench                    run every bench/*.py script in turn
#   make report [REPORT_ARGS=...] regenerate the README's figures (tools/readme_report.py)
#   make clean                    remove .venv and build/test leftovers

PYTHON = python3
VENV = .venv
VPY = $(VENV)/bin/python

ARGS =
PYTEST_ARGS =

# ROS 2 DDS isolation. Tests always use LOCALHOST; `make run` defaults to it.
# Override the domain from the environment or e.g. `make test ROS_DOMAIN_ID=42`.
ROS_DOMAIN_ID ?= 77
RUN_DISCOVERY_RANGE ?= LOCALHOST

TEST_ENV = ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_STATIC_PEERS= \
	ROS_DOMAIN_ID=$(ROS_DOMAIN_ID) PYTHONHASHSEED=0 MPLBACKEND=Agg
RUN_ENV = ROS_AUTOMATIC_DISCOVERY_RANGE=$(RUN_DISCOVERY_RANGE) ROS_DOMAIN_ID=$(ROS_DOMAIN_ID)

.PHONY: run figures test bench report clean

RUN_ARGS = --mode realtime --profile seed_steps --duration 10 --feedback both \
	--rrd out/run.rrd --summary-json out/run_summary.json --log-dir out/run_logs

run: $(VENV)/.stamp
	$(RUN_ENV) $(VPY) -m platform_graph.bringup $(RUN_ARGS) $(ARGS)

figures: $(VENV)/.stamp
	$(RUN_ENV) $(VPY) -m platform_apps.experiments $(ARGS)

test: $(VENV)/.stamp
	$(TEST_ENV) $(VPY) -m pytest -q test $(PYTEST_ARGS)

bench: $(VENV)/.stamp
	@set -e; for f in bench/*.py; do \
		[ -f "$$f" ] || continue; \
		echo ">>> $$f"; \
		$(TEST_ENV) PYTHONPATH="$$(pwd)$${PYTHONPATH:+:$$PYTHONPATH}" $(VPY) "$$f"; \
	done

REPORT_ARGS =
report: $(VENV)/.stamp
	$(TEST_ENV) $(VPY) tools/readme_report.py $(REPORT_ARGS)

$(VENV)/.stamp: requirements.lock
	$(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install --quiet --disable-pip-version-check --no-input --upgrade pip
	$(VPY) -m pip install --quiet --disable-pip-version-check --no-input -r requirements.lock
	touch $@

clean:
	rm -rf $(VENV) build install log .pytest_cache *.egg-info
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
