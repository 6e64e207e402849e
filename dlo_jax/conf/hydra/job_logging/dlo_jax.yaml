# The run's messages: plain on the console (tables stay readable), timestamped in the run
# directory's main.log (Hydra's file).
version: 1
formatters:
  plain:
    format: '%(message)s'
  stamped:
    format: '[%(asctime)s][%(name)s][%(levelname)s] %(message)s'
handlers:
  console:
    class: logging.StreamHandler
    formatter: plain
    stream: ext://sys.stdout
  file:
    class: logging.FileHandler
    formatter: stamped
    filename: ${hydra.runtime.output_dir}/${hydra.job.name}.log
root:
  level: INFO
  handlers: [console, file]
disable_existing_loggers: false
