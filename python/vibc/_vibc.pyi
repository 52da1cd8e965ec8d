"""Type stub of vibc's native module (python/src/lib.rs). Use the public
API in `vibc` (vibc/__init__.py), which wraps these."""

from typing import Dict, List, Optional, Tuple, Union

import numpy as np

class CompileError(Exception):
    """args: (text, diagnostics as dicts); `vibc.CompileError` wraps it."""

class ParameterError(ValueError): ...

class Model:
    @property
    def name(self) -> str: ...
    @property
    def parameters(self) -> List[Dict[str, Union[str, float, bool, None]]]: ...
    @property
    def variables(self) -> List[Dict[str, Union[str, bool, None]]]: ...
    @property
    def states(self) -> List[str]: ...
    @property
    def experiment(self) -> Tuple[float, float, float, float]: ...
    def to_json(self) -> str: ...
    def simulate(
        self,
        stop_time: Optional[float] = None,
        interval: Optional[float] = None,
        tol: Optional[float] = None,
        atol: Optional[float] = None,
        params: Optional[Dict[str, float]] = None,
        starts: Optional[Dict[str, float]] = None,
        vars: Optional[List[str]] = None,
    ) -> Tuple[np.ndarray, List[str], np.ndarray, Optional[Tuple[str, str, float, str]]]: ...

    def linearize(self, inputs: List[str], outputs: List[str], at: Union[str, float, None] = None,
                  input_values: Optional[Dict[str, float]] = None, params: Optional[Dict[str, float]] = None,
                  starts: Optional[Dict[str, float]] = None) -> Dict[str, object]: ...
    def modes(self, at: Union[str, float, None] = None, count: Optional[int] = None, near: Optional[float] = None,
              input_values: Optional[Dict[str, float]] = None, params: Optional[Dict[str, float]] = None,
              starts: Optional[Dict[str, float]] = None) -> List[Dict[str, object]]: ...
    def freqresp(self, input: str, output: str, omega: List[float], at: Union[str, float, None] = None,
                 input_values: Optional[Dict[str, float]] = None, params: Optional[Dict[str, float]] = None,
                 starts: Optional[Dict[str, float]] = None) -> Tuple[np.ndarray, np.ndarray]: ...

def compile(source: str, model: Optional[str] = None, set: Optional[List[str]] = None, lib: Optional[List[str]] = None) -> Model: ...
def from_json(text: str) -> Model: ...
def compile_count() -> int: ...
