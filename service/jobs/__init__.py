"""The job queue and its workers: claims, leases and completion (queue), the worker loop and pool
(worker), the one mesh -> descriptor computation (compute).
"""
