# torquecomp: `make demo` runs the main job, `make test` runs every check.
# Both set themselves up: a local virtual environment in .venv with the package
# installed (editable) and the extras they need (tools/setup-venv.sh).

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.torquecomp-installed
DEMO   := out/demo

.PHONY: all setup demo demo-fast test lint typecheck pytest results install clean

all: test

$(STAMP): pyproject.toml tools/setup-venv.sh
	PYTHON=$(PYTHON) sh tools/setup-venv.sh $(VENV)
	touch $(STAMP)

setup: $(STAMP)

# The main job: the HIL bench of the paper's scenario on python-can's virtual bus (simulator
# and daemon in real time, about a minute), printing C^ as it converges, then the plots.
demo: setup
	$(BIN)/torquecomp bench hil --out $(DEMO)
	$(BIN)/torquecomp plot $(DEMO)

# The same pipeline offline in a few seconds: simulate to a log, replay it, plot.
demo-fast: setup
	mkdir -p $(DEMO)-fast
	$(BIN)/vcan-sim --scenario paper --c-true 0.77 --log $(DEMO)-fast/paper.log --truth $(DEMO)-fast/truth.csv
	$(BIN)/torquecomp replay $(DEMO)-fast/paper.log --out $(DEMO)-fast
	$(BIN)/torquecomp plot $(DEMO)-fast

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: setup
	$(BIN)/mypy

pytest: setup
	$(BIN)/python -m pytest

test: lint typecheck pytest

# Every bench, then the README's Results section rebuilt from their JSON (several minutes).
results: setup
	$(BIN)/torquecomp bench accuracy --json results/accuracy.json
	$(BIN)/torquecomp bench accuracy --validation --json results/accuracy-validation.json
	$(BIN)/torquecomp bench accuracy --timing road --json results/accuracy-road.json
	$(BIN)/torquecomp bench accuracy --timing road --validation --json results/accuracy-road-validation.json
	$(BIN)/torquecomp bench faults --seeds 4 --json results/faults.json
	$(BIN)/torquecomp bench phases --json results/phases.json
	$(BIN)/torquecomp bench perf --json results/perf.json
	$(BIN)/torquecomp bench fleet --json results/fleet.json
	$(BIN)/torquecomp bench hil --quiet --json results/hil.json
	$(BIN)/torquecomp bench hil --quiet --flood 0.98 --json results/hil-flood.json
	$(BIN)/torquecomp bench report

# Deployment on a gateway (CAN_LINK=can0) or a bench (CAN_LINK=vcan0); docs/deployment.md.
PREFIX     ?= /opt/torquecomp
UNITDIR    ?= /etc/systemd/system
NETWORKDIR ?= /etc/systemd/network
MODLOADDIR ?= /etc/modules-load.d
CONFDIR    ?= /etc/torquecomp
CAN_LINK   ?= can0

install:
	test -x $(PREFIX)/venv/bin/python || $(PYTHON) -m venv $(PREFIX)/venv
	$(PREFIX)/venv/bin/pip install --no-cache-dir .
	$(PREFIX)/venv/bin/python -m compileall -q $(PREFIX)/venv
	install -d -m 0755 $(DESTDIR)$(UNITDIR) $(DESTDIR)$(NETWORKDIR) $(DESTDIR)$(MODLOADDIR) $(DESTDIR)$(CONFDIR)
	install -m 0644 systemd/torquecomp.service systemd/torquecomp@.service $(DESTDIR)$(UNITDIR)/
	install -m 0644 systemd/modules-load-torquecomp.conf $(DESTDIR)$(MODLOADDIR)/torquecomp.conf
	install -m 0644 systemd/80-$(CAN_LINK).network $(DESTDIR)$(NETWORKDIR)/
	if [ "$(CAN_LINK)" = vcan0 ]; then \
	    install -m 0644 systemd/80-vcan0.netdev $(DESTDIR)$(NETWORKDIR)/ && \
	    install -m 0644 systemd/vcan-sim.service $(DESTDIR)$(UNITDIR)/; fi
	install -m 0644 dbc/torquecomp_p2.dbc dbc/torquecomp_p2_fd.dbc $(DESTDIR)$(CONFDIR)/
	test -e $(DESTDIR)$(CONFDIR)/torquecomp.toml || \
	    install -m 0644 dbc/torquecomp.toml $(DESTDIR)$(CONFDIR)/torquecomp.toml
	test -e $(DESTDIR)$(CONFDIR)/torquecomp_fd.toml || \
	    install -m 0644 dbc/torquecomp_fd.toml $(DESTDIR)$(CONFDIR)/torquecomp_fd.toml
	if [ -z "$(DESTDIR)" ] && [ -d /run/systemd/system ]; then systemctl daemon-reload; fi

clean:
	rm -rf $(VENV) build out .pytest_cache .mypy_cache .ruff_cache *.egg-info

# Real-SocketCAN tests alone: directly where this kernel has vcan0 (or TORQUECOMP_VCAN), else in
# QEMU guests (make test runs them too, through tests/test_vm_vcan_suite.py).
.PHONY: test-vcan
test-vcan: setup
	tools/vm/test-vcan.sh
