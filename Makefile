# vibc — the two commands of the README:
#   make run    build vibc and run it on the seed's first example
#   make test   build and run every test
# Both first make sure the system packages the build needs are present
# (installed with apt-get, through sudo when not root).

CARGO ?= cargo
EXAMPLE ?= examples/spring_mass_damper.vib
# Debian packages the build needs, as `command:package` pairs. A C compiler
# and linker are needed by rustc itself; the runtime (SUNDIALS) will add
# cmake and libclang here.
SYSTEM_DEPS := cc:gcc

.PHONY: run test deps build release bench snapshots clean

deps:
	@missing=""; \
	for pair in $(SYSTEM_DEPS); do \
	  cmd=$${pair%%:*}; pkg=$${pair##*:}; \
	  command -v $$cmd >/dev/null 2>&1 || missing="$$missing $$pkg"; \
	done; \
	if [ -n "$$missing" ]; then \
	  echo "installing system packages:$$missing"; \
	  if [ "$$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi; \
	  $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq $$missing; \
	fi

build: deps
	$(CARGO) build --release

run: build
	./target/release/vibc check $(EXAMPLE)
	./target/release/vibc flatten $(EXAMPLE)

test: deps
	$(CARGO) test --workspace

release: build

# The flattening benchmark of BENCHMARKS.md.
bench: build
	bash bench/flatten_chain.sh

# Rewrite the golden files after a deliberate change; review the diff.
snapshots: deps
	INSTA_UPDATE=always $(CARGO) test --workspace

clean:
	$(CARGO) clean
