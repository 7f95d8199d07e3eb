"""dm_env_rpc's own compliance suite against `ara3c serve`.

Run by tests/remote_python.rs with the address of a running server in ARA3C_SERVER
(HOST:PORT); ARA3C_SERVER_KIND=gym for examples/gym_pendulum_server.py, which takes no
physics settings. Each test class binds one of the reference package's abstract compliance
classes to that server; each test gets its own connection and world.
"""

import os

from absl.testing import absltest
import grpc
import numpy as np

from dm_env_rpc.v1 import connection as dm_env_rpc_connection
from dm_env_rpc.v1 import dm_env_adaptor
from dm_env_rpc.v1 import dm_env_rpc_pb2
from dm_env_rpc.v1 import error
from dm_env_rpc.v1 import tensor_utils
from dm_env_rpc.v1.compliance import create_destroy_world
from dm_env_rpc.v1.compliance import join_leave_world
from dm_env_rpc.v1.compliance import reset
from dm_env_rpc.v1.compliance import reset_world
from dm_env_rpc.v1.compliance import step

ADDRESS = os.environ["ARA3C_SERVER"]


def _connect():
    return dm_env_rpc_connection.Connection(grpc.insecure_channel(ADDRESS))


class _Fixture:
    """A connection and a world, created in setUp and freed in tearDown."""

    join = True

    def setUp(self):
        super().setUp()
        self._connection = _connect()
        self._world_name = self._connection.send(
            dm_env_rpc_pb2.CreateWorldRequest(
                settings={"seed": tensor_utils.pack_tensor(0),
                          "difficulty": tensor_utils.pack_tensor(0.25)})).world_name
        self._specs = None
        if self.join:
            self._specs = self._connection.send(
                dm_env_rpc_pb2.JoinWorldRequest(world_name=self._world_name)).specs

    def tearDown(self):
        try:
            super().tearDown()
        finally:
            self._free()

    def _free(self):
        try:
            self._connection.send(dm_env_rpc_pb2.LeaveWorldRequest())
            self._connection.send(
                dm_env_rpc_pb2.DestroyWorldRequest(world_name=self._world_name))
        finally:
            self._connection.close()

    @property
    def connection(self):
        return self._connection

    @property
    def world_name(self):
        return self._world_name


class StepTest(_Fixture, step.Step):

    @property
    def specs(self):
        return self._specs

    @property
    def required_actions(self):
        # The protagonist's torque is required in every running step.
        uid, spec = next((u, s) for u, s in self._specs.actions.items()
                         if s.name == "protagonist")
        return {uid: tensor_utils.pack_tensor(np.zeros(1), dtype=spec.dtype)}


class ResetTest(_Fixture, reset.Reset):
    join = False

    def join_world(self):
        return self._connection.send(
            dm_env_rpc_pb2.JoinWorldRequest(world_name=self._world_name)).specs


class ResetWorldTest(_Fixture, reset_world.ResetWorld):
    join = False


class JoinLeaveWorldTest(_Fixture, join_leave_world.JoinLeaveWorld):
    join = False

    @property
    def invalid_join_settings(self):
        return {"no_such_setting": tensor_utils.pack_tensor(1)}


class CreateDestroyWorldTest(create_destroy_world.CreateDestroyWorld):

    def setUp(self):
        super().setUp()
        self._connection = _connect()

    def tearDown(self):
        self._connection.close()
        super().tearDown()

    @property
    def connection(self):
        return self._connection

    @property
    def required_world_settings(self):
        return {}

    @property
    def invalid_world_settings(self):
        return {
            "no_such_setting": tensor_utils.pack_tensor(1.0),
            "m": tensor_utils.pack_tensor(-1.0),
            "difficulty": tensor_utils.pack_tensor(float("nan")),
            "seed": tensor_utils.pack_tensor(-3),
            "actuator": tensor_utils.pack_tensor("three-motors"),
        }

    @property
    def has_multiple_world_support(self):
        return True


@absltest.skipIf(os.environ.get("ARA3C_SERVER_KIND", "ara3c") != "ara3c",
                 "uses ara3c's physics settings")
class ClientExampleTest(absltest.TestCase):
    """The Python client of docs/remote-envs.md: dm_env's interface over the connection."""

    def test_dm_env_episode(self):
        connection = _connect()
        env, world_name = dm_env_adaptor.create_and_join_world(
            connection,
            create_world_settings={"seed": 1, "difficulty": 0.5, "time_limit": 5},
            join_world_settings={})
        try:
            self.assertEqual(env.observation_spec()["observation"].shape, (3,))
            bound = env.action_spec()["adversary"].maximum
            self.assertAlmostEqual(float(bound), 1.0)  # 0.5 × max_torque 2
            timestep = env.reset()
            self.assertTrue(timestep.first())
            total, steps = 0.0, 0
            while True:
                timestep = env.step({"protagonist": np.array([0.5]),
                                     "adversary": np.array([-1.0])})
                total += timestep.reward
                steps += 1
                if timestep.last():
                    break
            self.assertEqual(steps, 5)
            self.assertEqual(timestep.discount, 1.0)  # truncated, not terminal
            self.assertLess(total, 0.0)
            env.reset()
            with self.assertRaises(error.DmEnvRpcError):
                env.step({"protagonist": np.array([np.nan])})
            # The world is still usable after the refused step.
            self.assertTrue(env.step({"protagonist": np.array([0.0])}).mid())
        finally:
            env.close()
            connection.send(dm_env_rpc_pb2.DestroyWorldRequest(world_name=world_name))
            connection.close()


if __name__ == "__main__":
    absltest.main()
