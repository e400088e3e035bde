//! `cairn-onboard`: the agent that runs on each drone's companion computer.
