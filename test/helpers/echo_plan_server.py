"""Minimal PlanMotion service for cross-process tests (not a test module).

Answers every request with SUCCESS and echoes parts of the request back:
  message          = "echo:<robot>:<preset>"
  plan_id          = "echo-<n>" (n counts requests)
  contact_sequence = one phase per surface, named after it, duration 0.5
  violations       = options.population_size
Prints "READY <service name>" on stdout once the service exists. Stops on SIGINT/SIGTERM.

Usage: python echo_plan_server.py [service_name]
"""
import signal
import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from tocsd_msgs.msg import ContactPhase
from tocsd_msgs.srv import PlanMotion


class EchoPlanServer(Node):
    def __init__(self, service_name):
        super().__init__('tocsd_echo_plan_server')
        self.count = 0
        self.srv = self.create_service(PlanMotion, service_name, self.on_request)

    def on_request(self, request, response):
        self.count += 1
        response.error_code = PlanMotion.Response.SUCCESS
        response.message = f'echo:{request.robot}:{request.environment.preset}'
        response.feasible = True
        response.violations = int(request.options.population_size)
        response.plan_id = f'echo-{self.count}'
        response.contact_sequence = [
            ContactPhase(end_effectors=[s.name], duration=0.5)
            for s in request.environment.surfaces]
        response.joint_trajectory.joint_names = ['j1', 'j2']
        return response


def main():
    name = sys.argv[1] if len(sys.argv) > 1 else 'plan_motion'
    signal.signal(signal.SIGTERM, lambda *_: rclpy.try_shutdown())
    rclpy.init()
    node = EchoPlanServer(name)
    print('READY', node.srv.srv_name, flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
