"""Observation entries that are codes read by their largest entry, decoded before an actor reads them.

A code names one choice among k by its largest entry: speaker_listener's message is one-hot (the speaker's word
among three), the speaker's goal colour has one bright channel (0.65, the others 0.15) naming the landmark. An actor
that reads the one-hot vector of the code's argmax instead of its raw entries reads the choice unperturbed under
every l_inf perturbation smaller than half the code's margin (largest entry minus the second): radius below 1/2
for a one-hot word, below 1/4 for the colours, at no cost on clean codes. This is input discretisation (feature
squeezing, Xu et al., NDSS 2018) at the resolution of the code; at half the margin and above a perturbed code can
tie with or pass another choice and decoding defends nothing. The decoded entries carry no gradient, so gradient
attacks and the actor's training ignore them.

Which entries form codes is env knowledge: registrations declare it
(:meth:`~sb3_rmarl.wrappers.EnvRegistration.one_hot_inputs`); the policies take the result as
``policy_kwargs={"one_hot_inputs": ...}``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch as th

from sb3_rmarl.common.layout import AgentLayout

OneHotInputs = dict[str, list[list[int]]]


def check_one_hot_inputs(value: Mapping[str, Sequence[Sequence[int]]] | None, layout: AgentLayout) -> OneHotInputs:
    """``agent -> [entries of one code, ...]`` checked against the team: known agents, entry indices inside the
    agent's true observation, at least two entries per code, no entry in two codes. ``None`` is no codes."""
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise ValueError(f"one_hot_inputs must map agent name -> list of entry lists, got {value!r}")
    checked: OneHotInputs = {}
    for agent, codes in value.items():
        if agent not in layout.names:
            raise ValueError(f"one_hot_inputs names agent {agent!r}, which is not in the team {list(layout.names)}")
        obs_dim = layout.obs_dims[layout.names.index(agent)]
        if isinstance(codes, (str, bytes)) or not isinstance(codes, Sequence):
            raise ValueError(f"one_hot_inputs[{agent!r}] must be a list of entry lists, got {codes!r}")
        seen: set[int] = set()
        checked[agent] = []
        for code in codes:
            entries = list(code) if isinstance(code, Sequence) and not isinstance(code, (str, bytes)) else None
            if (
                entries is None
                or len(entries) < 2
                or not all(isinstance(entry, int) and not isinstance(entry, bool) for entry in entries)
                or not all(0 <= entry < obs_dim for entry in entries)
            ):
                raise ValueError(
                    f"one_hot_inputs[{agent!r}]: each code must list at least two entry indices in [0, {obs_dim}) "
                    f"(the agent's observation size), got {code!r}"
                )
            repeated = sorted(seen & set(entries)) or sorted({entry for entry in entries if entries.count(entry) > 1})
            if repeated:
                raise ValueError(f"one_hot_inputs[{agent!r}]: entries {repeated} stand in two codes or twice in one")
            seen |= set(entries)
            checked[agent].append([int(entry) for entry in entries])
    return {agent: codes for agent, codes in checked.items() if codes}


def one_hot_groups(inputs: OneHotInputs, layout: AgentLayout) -> list[tuple[int, list[int]]]:
    """``(agent index, entries)`` of every code, in agent order."""
    return [(layout.names.index(agent), entries) for agent in layout.names for entries in inputs.get(agent, [])]


def decode_one_hot_(obs: th.Tensor, groups: list[tuple[int, list[int]]]) -> th.Tensor:
    """Replace each code's entries of ``obs`` ``[..., n_agents, obs_dim]`` by the one-hot vector of their argmax,
    in place (ties: the first entry); returns ``obs``."""
    for agent, entries in groups:
        first, size = entries[0], len(entries)
        if entries == list(range(first, first + size)):
            # consecutive entries are a view: decoded where they lie, without the gather and scatter of indexing
            code = obs[..., agent, first : first + size]
            index = code.argmax(dim=-1, keepdim=True)
            code.zero_().scatter_(-1, index, 1.0)
            continue
        code = obs[..., agent, entries]
        obs[..., agent, entries] = th.nn.functional.one_hot(code.argmax(dim=-1), size).to(obs.dtype)
    return obs


def decoded(obs: th.Tensor, groups: list[tuple[int, list[int]]]) -> th.Tensor:
    """What an actor reads of ``obs``: a copy with every code decoded (the other entries keep their gradient), or
    ``obs`` itself without codes."""
    return decode_one_hot_(obs.clone(), groups) if groups else obs


def decoded_mask(groups: list[tuple[int, list[int]]], layout: AgentLayout, device: Any = None) -> th.Tensor:
    """``[n_agents, max_obs_dim]``: 0 on the entries of a code (they carry no gradient), 1 elsewhere."""
    mask = th.ones(layout.n_agents, layout.max_obs_dim, device=device)
    for agent, entries in groups:
        mask[agent, entries] = 0.0
    return mask
