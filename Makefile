# vibc — the two commands of the README:
#   make run    build vibc and run it on the seed's first example
#   make test   build and run every test
# Both first make sure the system packages the build needs are present
# (installed with apt-get, through sudo when not root).

CARGO ?= cargo
EXAMPLE ?= examples/spring_mass_damper.vib
# Debian packages the build needs, as `check:package` pairs, where check is
# a command on PATH or an absolute file path. A C compiler and linker are
# needed by rustc itself; cmake and libclang build the vendored SUNDIALS of
# the runtime (sundials-sys compiles it, bindgen reads its headers).
# Python 3 with venv runs the Python-based tests in one pinned environment
# (target/venv, from tests/requirements.txt): FMPy, the independent FMI
# implementation the FMU tests check vibc's FMUs with, and Playwright,
# which drives Debian's Chromium in the browser tests of `vibc serve`.
SYSTEM_DEPS := cc:gcc cmake:cmake /usr/lib/llvm-14/lib/libclang.so:libclang-dev python3:python3 chromium:chromium

.PHONY: run test deps tools build release bench snapshots screenshots clean

deps:
	@missing=""; \
	for pair in $(SYSTEM_DEPS); do \
	  cmd=$${pair%%:*}; pkg=$${pair##*:}; \
	  case $$cmd in \
	    /*) [ -e $$cmd ] || ls /usr/lib/llvm-*/lib/libclang.so >/dev/null 2>&1 || missing="$$missing $$pkg" ;; \
	    *) command -v $$cmd >/dev/null 2>&1 || missing="$$missing $$pkg" ;; \
	  esac; \
	done; \
	if command -v python3 >/dev/null 2>&1 && ! python3 -c 'import ensurepip, venv' >/dev/null 2>&1; then missing="$$missing python3-venv"; fi; \
	if ! command -v python3 >/dev/null 2>&1; then missing="$$missing python3-venv"; fi; \
	if [ -n "$$missing" ]; then \
	  echo "installing system packages:$$missing"; \
	  if [ "$$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi; \
	  $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq $$missing; \
	fi

# rustfmt and clippy, which `make test` runs, are rustup components that a
# minimal toolchain leaves out: add them when `cargo fmt` / `cargo clippy`
# is missing.
tools:
	@if ! $(CARGO) fmt --version >/dev/null 2>&1 || ! $(CARGO) clippy --version >/dev/null 2>&1; then \
	  command -v rustup >/dev/null 2>&1 || { echo "make test needs rustfmt and clippy: install them with your Rust toolchain"; exit 1; }; \
	  echo "installing rustup components: rustfmt clippy"; \
	  rustup component add rustfmt clippy; \
	fi

build: deps
	$(CARGO) build --release

run: build
	./target/release/vibc check $(EXAMPLE)
	./target/release/vibc flatten --stage reduced $(EXAMPLE)
	./target/release/vibc run $(EXAMPLE) --stats --out target/$(notdir $(EXAMPLE:.vib=.csv)) --plot target/$(notdir $(EXAMPLE:.vib=.svg))

# Format, lints (the workspace's [workspace.lints] and clippy.toml, every
# warning an error) and documentation first, then every test. clippy and
# rustdoc check the dependencies as `cargo check` does, in the dev
# profile, so after the first run only the workspace's own crates are
# checked again.
test: deps tools
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets -- -D warnings
	RUSTDOCFLAGS="-D warnings" $(CARGO) doc --workspace --no-deps
	$(CARGO) test --workspace

release: build

# The flattening benchmark of BENCHMARKS.md.
bench: build
	bash bench/flatten_chain.sh

# Rewrite the golden files after a deliberate change; review the diff.
snapshots: deps
	INSTA_UPDATE=always $(CARGO) test --workspace

# The README's screenshots of `vibc serve` (docs/images/serve-*.png), taken
# by the browser test's script; `make test` writes its own to target/.
screenshots: deps
	$(CARGO) build
	bash bench/serve_screenshots.sh docs/images

clean:
	$(CARGO) clean
