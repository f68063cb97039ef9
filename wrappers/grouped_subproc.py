"""A subprocess VecEnv that runs several envs per worker process: one pipe round trip per worker and step.

SB3's ``SubprocVecEnv`` gives every env its own process, so a vec-env step costs two pipe messages
per env (the action out, the results back). An mpe2 step takes a fraction of a millisecond, so on
a machine with few cores the messages and the context switches cost more than the parallelism gains:
on 2 cores, MADDPG collects fewer frames/s with 2-10 ``SubprocVecEnv`` envs than with one in-process env.

:class:`GroupedSubprocVecEnv` starts ``n_workers`` processes (one per core by default) and gives each
a contiguous group of the envs, held there as an SB3 ``DummyVecEnv``. A vec-env step sends each
worker its slice of the actions in one message and gathers one message back per worker, so 10 envs
in 2 workers cost 2 round trips per step and the two groups step at the same time on the two cores.

Everything a caller sees is what the ``DummyVecEnv`` of the same envs gives: observations (through
a VecEnv observation buffer), float32 rewards, bool dones, infos (``TimeLimit.truncated``,
``terminal_observation`` on auto-reset, Monitor's ``episode``), ``reset_infos``, seeding through
:meth:`~stable_baselines3.common.vec_env.VecEnv.seed` and ``set_options``, and the per-env
``get_attr`` / ``set_attr`` / ``env_method`` / ``env_is_wrapped`` answers. An exception raised in a
worker (an env error, a missing attribute) is raised again here, with the worker's traceback as a note.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import traceback
import warnings
from collections import OrderedDict
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
from stable_baselines3.common.vec_env.base_vec_env import (
    CloudpickleWrapper,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)
from stable_baselines3.common.vec_env.util import dict_to_obs, obs_space_info

from sb3_rmarl.common.validation import check_integer

# seconds close() waits for a worker to exit by itself before terminating it
_JOIN_TIMEOUT_S = 10.0


def _reply_error(remote: Connection, error: BaseException) -> None:
    """Send ``error`` to the learner; an exception that cannot be pickled is sent as a RuntimeError."""
    worker_traceback = traceback.format_exc()
    if hasattr(error, "add_note"):  # Python >= 3.11: the learner shows where it failed in the worker
        error.add_note(f"raised in a GroupedSubprocVecEnv worker:\n{worker_traceback}")
    try:
        remote.send((False, error))
    except Exception:  # pickling failed before anything was written: the pipe is still in step
        remote.send((False, RuntimeError(f"{type(error).__name__}: {error} (in a GroupedSubprocVecEnv worker)")))


def _group_worker(remote: Connection, parent_remote: Connection, env_fns_wrapper: CloudpickleWrapper) -> None:
    """Build a ``DummyVecEnv`` of this worker's envs and answer the learner's commands until ``close``.

    Every command gets exactly one reply, ``(True, result)`` or ``(False, exception)``, so the pipe
    stays in step with the learner whatever fails.
    """
    parent_remote.close()  # the learner's end: only the learner may hold it open
    try:
        venv = DummyVecEnv(env_fns_wrapper.var)
    except Exception as error:
        _reply_error(remote, error)
        remote.close()
        return
    remote.send((True, (venv.observation_space, venv.action_space, venv.metadata)))
    while True:
        try:
            command, data = remote.recv()
        except (EOFError, KeyboardInterrupt):  # the learner is gone, or Ctrl-C reached the whole group
            break
        if command == "close":
            try:
                venv.close()
            finally:
                remote.close()
            break
        try:
            if command == "step":
                obs, rewards, dones, infos = venv.step(data)
                # only the envs that were reset have new reset infos (as DummyVecEnv updates them)
                reset_infos = [(index, venv.reset_infos[index]) for index in np.flatnonzero(dones).tolist()]
                result: Any = (obs, rewards, dones, infos, reset_infos)
            elif command == "reset":
                seeds, options, send_action_space = data
                venv._seeds, venv._options = list(seeds), list(options)
                obs = venv.reset()
                result = (obs, list(venv.reset_infos), venv.action_space if send_action_space else None)
            elif command == "get_attr":
                result = venv.get_attr(data[0], indices=data[1])
            elif command == "has_attr":
                result = venv.has_attr(data)
            elif command == "set_attr":
                venv.set_attr(data[0], data[1], indices=data[2])
                result = [None] * len(data[2])  # one answer per env, as the other per-env commands
            elif command == "env_method":
                name, args, kwargs, indices = data
                result = venv.env_method(name, *args, indices=indices, **kwargs)
            elif command == "env_is_wrapped":
                result = venv.env_is_wrapped(data[0], indices=data[1])
            elif command == "get_images":
                result = venv.get_images()
            else:
                raise NotImplementedError(f"GroupedSubprocVecEnv worker has no command {command!r}")
        except KeyboardInterrupt:
            break
        except Exception as error:
            _reply_error(remote, error)
            continue
        try:
            remote.send((True, result))
        except Exception as error:  # e.g. an attribute that cannot be pickled
            _reply_error(remote, error)


def _copy_random_generators(source: spaces.Space, target: spaces.Space) -> None:
    """Give ``target`` (and its sub-spaces) the random generators of ``source``, a pickled copy of it."""
    target._np_random = source._np_random
    if isinstance(target, spaces.Dict):
        for key, subspace in target.spaces.items():
            _copy_random_generators(source.spaces[key], subspace)
    elif isinstance(target, spaces.Tuple):
        for source_subspace, subspace in zip(source.spaces, target.spaces):
            _copy_random_generators(source_subspace, subspace)


class GroupedSubprocVecEnv(VecEnv):
    """``n_envs`` envs in ``n_workers`` subprocesses, each stepping a contiguous group of them (see module doc).

    Worker ``w`` holds the envs ``groups[w]`` (a ``range``; the groups differ in size by at most one,
    the first ones being the larger) as a ``DummyVecEnv``. Spaces and ``metadata`` are env 0's, as
    for ``DummyVecEnv``. ``DummyVecEnv``'s action space *is* env 0's, which a seeded reset of a
    :class:`~sb3_rmarl.wrappers.MultiAgentJointEnv` reseeds: so after a reset that seeds env 0, this
    VecEnv's action space takes the random generator of env 0's action space, and samples the same.

    .. warning::

        As with ``SubprocVecEnv``, the 'forkserver' and 'spawn' start methods import the code that
        builds the envs in each worker: a script that builds this VecEnv at import time must do so
        under ``if __name__ == "__main__":``.

    :param env_fns: functions that each build one env (pickled with cloudpickle for the workers).
    :param n_workers: number of worker processes, from 1 to ``len(env_fns)``; by default
        ``min(len(env_fns), os.cpu_count())``.
    :param start_method: how the workers are started, one of ``multiprocessing.get_all_start_methods()``;
        by default 'forkserver' where available, else 'spawn' (as ``SubprocVecEnv``).
    """

    def __init__(
        self,
        env_fns: Sequence[Callable[[], gym.Env]],
        n_workers: int | None = None,
        start_method: str | None = None,
    ) -> None:
        self.closed = True  # until the workers exist: close() has nothing to do
        self.waiting = False
        self.remotes: list[Connection] = []
        self.processes: list[Any] = []
        n_envs = len(env_fns)
        if n_envs == 0:
            raise ValueError("GroupedSubprocVecEnv needs at least one env function, got none")
        if n_workers is None:
            n_workers = min(n_envs, os.cpu_count() or 1)
        n_workers = check_integer("n_workers", n_workers)  # a plain int: a NumPy integer would leak into groups
        if not 1 <= n_workers <= n_envs:
            raise ValueError(f"n_workers must be between 1 and the number of envs ({n_envs}), got {n_workers}")
        if start_method is None:
            # fork is not thread safe (https://github.com/DLR-RM/stable-baselines3/issues/217): forkserver where
            # there is one, as SubprocVecEnv
            start_method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        elif start_method not in mp.get_all_start_methods():
            raise ValueError(
                f"start_method {start_method!r} is not available here; use one of {mp.get_all_start_methods()}"
            )
        context = mp.get_context(start_method)

        # contiguous groups, sizes differing by at most one: env k is on the worker holding range(start, stop)
        sizes = [n_envs // n_workers + (worker < n_envs % n_workers) for worker in range(n_workers)]
        bounds = np.cumsum([0, *sizes]).tolist()
        self.groups: list[range] = [range(bounds[w], bounds[w + 1]) for w in range(n_workers)]
        self.n_workers = n_workers
        # (worker, index in the worker's DummyVecEnv) of each env
        self._locations = [(worker, k - group.start) for worker, group in enumerate(self.groups) for k in group]

        self.closed = False
        try:
            for group in self.groups:
                remote, work_remote = context.Pipe()
                env_fns_wrapper = CloudpickleWrapper([env_fns[k] for k in group])
                # daemon: a crashed learner must not leave workers waiting forever
                process = context.Process(
                    target=_group_worker, args=(work_remote, remote, env_fns_wrapper), daemon=True
                )
                process.start()
                work_remote.close()  # the worker's end now lives in the worker
                self.remotes.append(remote)
                self.processes.append(process)
            # every worker says whether its envs were built, so a failing env fn fails here
            descriptions = self._gather(range(n_workers))
        except BaseException:
            self.close()
            raise
        observation_space, action_space, metadata = descriptions[0]
        super().__init__(n_envs, observation_space, action_space)
        self.metadata = metadata  # env 0's, as DummyVecEnv
        self._keys, shapes, dtypes = obs_space_info(observation_space)
        self._buf_obs = OrderedDict(
            (key, np.zeros((n_envs, *tuple(shapes[key])), dtype=dtypes[key])) for key in self._keys
        )

    # ----- messages --------------------------------------------------------------------------------
    def _send_all(self, workers: Sequence[int], command: str, data: Sequence[Any]) -> None:
        """Send ``command`` to each worker, ``data[i]`` to ``workers[i]``.

        If one send fails (a dead worker, data that cannot be pickled), the replies of the workers
        already sent to are read and dropped before raising, so that every pipe stays in step.
        """
        for position, worker in enumerate(workers):
            try:
                self.remotes[worker].send((command, data[position]))
            except BaseException as error:
                self._gather_quietly(workers[:position])
                if isinstance(error, (BrokenPipeError, ConnectionResetError, EOFError)):
                    raise RuntimeError(self._dead_worker_message(worker)) from error
                raise

    def _gather(self, workers: Sequence[int]) -> list[Any]:
        """One reply from each worker, in order; the first worker error is raised once all have replied.

        Every reply is read before raising, so that no answer is left in a pipe for a later command.
        """
        replies, first_error = [], None
        for worker in workers:
            try:
                ok, payload = self.remotes[worker].recv()
            except (EOFError, ConnectionResetError) as error:
                ok, payload = False, RuntimeError(self._dead_worker_message(worker))
                payload.__cause__ = error
            if not ok and first_error is None:
                first_error = payload
            replies.append(payload if ok else None)
        if first_error is not None:
            raise first_error
        return replies

    def _dead_worker_message(self, worker: int) -> str:
        group = self.groups[worker]
        return (
            f"GroupedSubprocVecEnv worker {worker} (envs {group.start}..{group.stop - 1}) has exited "
            f"(exit code {self.processes[worker].exitcode}); close this VecEnv and build a new one"
        )

    def _check_ready(self, what: str) -> None:
        if self.closed:
            raise RuntimeError(f"GroupedSubprocVecEnv.{what}: this VecEnv is closed")
        if self.waiting:
            raise RuntimeError(f"GroupedSubprocVecEnv.{what}: a step_async is pending; call step_wait first")

    def _per_worker(self, indices: VecEnvIndices) -> tuple[list[int], dict[int, list[int]], list[tuple[int, int]]]:
        """The workers concerned, each one's local indices (in the requested order), and where each answer is.

        :return: ``(workers, local_indices, positions)``: answer ``i`` is ``positions[i] = (worker, j)``,
            the ``j``-th answer of that worker.
        """
        local_indices: dict[int, list[int]] = {}
        positions = []
        for index in self._get_indices(indices):
            if not -self.num_envs <= index < self.num_envs:  # negative indices count from the end, as a list's
                raise IndexError(f"env index {index} is out of range for {self.num_envs} envs")
            worker, local = self._locations[index]
            positions.append((worker, len(local_indices.setdefault(worker, []))))
            local_indices[worker].append(local)
        return sorted(local_indices), local_indices, positions

    def _ask_envs(self, command: str, indices: VecEnvIndices, make_data: Callable[[list[int]], Any]) -> list[Any]:
        """Send ``command`` to the workers holding ``indices``; the answers, in the order of ``indices``."""
        self._check_ready(command)
        workers, local_indices, positions = self._per_worker(indices)
        self._send_all(workers, command, [make_data(local_indices[worker]) for worker in workers])
        answers = dict(zip(workers, self._gather(workers)))
        return [answers[worker][j] for worker, j in positions]

    # ----- SB3 VecEnv API --------------------------------------------------------------------------
    def step_async(self, actions: np.ndarray) -> None:
        """Send each worker the actions of its envs (``actions[k]`` is env ``k``'s).

        :param actions: one action per env.
        """
        self._check_ready("step_async")
        try:
            n_actions = len(actions)
        except TypeError:
            n_actions = None
        if n_actions != self.num_envs:
            raise ValueError(
                f"GroupedSubprocVecEnv.step_async: expected one action per env ({self.num_envs}), got "
                f"{'an unsized ' + type(actions).__name__ if n_actions is None else n_actions}"
            )
        self._send_all(range(self.n_workers), "step", [actions[group.start : group.stop] for group in self.groups])
        self.waiting = True

    def step_wait(self) -> VecEnvStepReturn:
        """Gather the workers' results in env order (envs that finished were reset, as in ``DummyVecEnv``).

        :return: observations, rewards (float32), dones (bool), infos (one dict per env).
        """
        if not self.waiting:
            raise RuntimeError("GroupedSubprocVecEnv.step_wait: call step_async first")
        try:
            results = self._gather(range(self.n_workers))
        finally:
            self.waiting = False
        infos: list[dict[str, Any]] = []
        for group, (obs, _, _, group_infos, reset_infos) in zip(self.groups, results):
            self._save_obs(group, obs)
            infos.extend(group_infos)
            for local, reset_info in reset_infos:
                self.reset_infos[group.start + local] = reset_info
        rewards = np.concatenate([result[1] for result in results])
        dones = np.concatenate([result[2] for result in results])
        return self._obs_from_buf(), rewards, dones, infos

    def reset(self) -> VecEnvObs:
        """Reset every env, with the seeds and options set by ``seed()`` / ``set_options()`` (used once).

        :return: the first observations.
        """
        if self.waiting:  # a pending step is cancelled: its results are read and dropped
            self.waiting = False
            self._gather_quietly(range(self.n_workers))
        self._check_ready("reset")
        # after a seeded reset of env 0, DummyVecEnv's action space (env 0's) samples from env 0's new generator
        seeds_env_0 = self._seeds[0] is not None
        data = [
            (self._seeds[group.start : group.stop], self._options[group.start : group.stop], worker == 0)
            for worker, group in enumerate(self.groups)
        ]
        self._send_all(range(self.n_workers), "reset", data)
        results = self._gather(range(self.n_workers))
        for group, (obs, reset_infos, _) in zip(self.groups, results):
            self._save_obs(group, obs)
            self.reset_infos[group.start : group.stop] = reset_infos
        if seeds_env_0:
            _copy_random_generators(results[0][2], self.action_space)
        self._reset_seeds()
        self._reset_options()
        return self._obs_from_buf()

    def close(self) -> None:
        """Stop the workers (closing their envs) and wait for them; calling it again does nothing."""
        if self.closed:
            return
        self.closed = True
        if self.waiting:
            self.waiting = False
            self._gather_quietly(range(self.n_workers))
        for remote in self.remotes:
            with contextlib.suppress(OSError):  # that worker is already gone
                remote.send(("close", None))
        for process in self.processes:
            process.join(_JOIN_TIMEOUT_S)
            if process.is_alive():  # stuck in an env's close: do not hang the learner
                process.terminate()
                process.join()
        # the learner's pipe ends, or they stay open until garbage collection (file descriptors)
        for remote in self.remotes:
            remote.close()

    def _gather_quietly(self, workers: Sequence[int]) -> None:
        """Read (and drop) one pending reply from each of ``workers``, whatever it is."""
        for worker in workers:
            with contextlib.suppress(EOFError, OSError):
                self.remotes[worker].recv()

    def get_images(self) -> Sequence[np.ndarray | None]:
        """Each env's ``render()`` image (``render_mode`` must be 'rgb_array', as in SB3's VecEnvs)."""
        if self.render_mode != "rgb_array":
            warnings.warn(
                f"The render mode is {self.render_mode}, but this method assumes it is `rgb_array` to obtain images.",
                stacklevel=2,
            )
            return [None for _ in range(self.num_envs)]
        self._check_ready("get_images")
        self._send_all(range(self.n_workers), "get_images", [None] * self.n_workers)
        return [image for images in self._gather(range(self.n_workers)) for image in images]

    def has_attr(self, attr_name: str) -> bool:
        """Whether every env has the attribute (checked in the workers: the value is never pickled)."""
        self._check_ready("has_attr")
        self._send_all(range(self.n_workers), "has_attr", [attr_name] * self.n_workers)
        return all(self._gather(range(self.n_workers)))

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The attribute of each env in ``indices`` (through its wrappers), in the order of ``indices``."""
        return self._ask_envs("get_attr", indices, lambda local: (attr_name, local))

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set the attribute on each env in ``indices`` (on its outermost wrapper, as SB3's VecEnvs)."""
        self._ask_envs("set_attr", indices, lambda local: (attr_name, value, local))

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        """Call the method of each env in ``indices``; the return values, in the order of ``indices``."""
        return self._ask_envs("env_method", indices, lambda local: (method_name, method_args, method_kwargs, local))

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        """Whether each env in ``indices`` is wrapped in ``wrapper_class``, in the order of ``indices``."""
        return self._ask_envs("env_is_wrapped", indices, lambda local: (wrapper_class, local))

    # ----- observation buffer ----------------------------------------------------------------------
    def _save_obs(self, group: range, obs: VecEnvObs) -> None:
        for key in self._keys:
            self._buf_obs[key][group.start : group.stop] = obs if key is None else obs[key]  # type: ignore[index]

    def _obs_from_buf(self) -> VecEnvObs:
        # fresh arrays at every call, as DummyVecEnv's deepcopy: callers may keep (or write into) them
        return dict_to_obs(self.observation_space, OrderedDict((key, buf.copy()) for key, buf in self._buf_obs.items()))
