"""Simulates a vibc FMU with FMPy: the seed's Example 1 with a stiffer spring
and another initial position, through Model Exchange (FMPy's CVode) and
Co-Simulation (vibc's IDA inside the FMU), printing the mass's position.

    vibc export-fmu examples/spring_mass_damper.vib -o SpringMassDamper.fmu
    python3 examples/python/simulate_fmu.py SpringMassDamper.fmu

`make test` runs it (with FMPy from PyPI in target/fmpy-venv) and checks
the printed numbers against the closed form.
"""
import sys

from fmpy import simulate_fmu


def main(fmu):
    for interface in ("ModelExchange", "CoSimulation"):
        result = simulate_fmu(
            fmu,
            fmi_type=interface,
            stop_time=10,
            output_interval=0.5,
            relative_tolerance=1e-9,
            # A parameter and a start value, set before initialization.
            start_values={"springDamper.c": 2000, "mass.s": -0.02},
            output=["mass.s"],
        )
        for t, x in zip(result["time"], result["mass.s"]):
            print(f"{interface} {t:.17g} {x:.17g}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "SpringMassDamper.fmu")
