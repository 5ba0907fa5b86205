# Browser tests (SPEC §7): the dashboard in Debian's headless Chromium, driven by playwright-core
# from npm (tests/browser/package-lock.json; scripts/setup.sh installs both), against a real
# `softarm serve` on the simulated plant. Node's own test runner runs them. mcap.test.mjs reads the
# MCAP export with @mcap/core, fzstd, @foxglove/schemas and ajv; foxglove.test.mjs uses
# @foxglove/ws-protocol, ws, @foxglove/schemas and ajv (the same lock file).
find_program(NODE_EXECUTABLE NAMES node nodejs)

set(browser_env
    SOFTARM_BIN=$<TARGET_FILE:softarm>
    SOFTARM_SOURCE_DIR=${CMAKE_SOURCE_DIR}
    SOFTARM_ARTEFACTS=${CMAKE_CURRENT_BINARY_DIR}/artefacts)

if(NODE_EXECUTABLE)
  # The backbone kinematics the views draw, against hand-derived values (no browser).
  add_test(NAME browser_kinematics
           COMMAND ${NODE_EXECUTABLE} --test ${CMAKE_CURRENT_SOURCE_DIR}/kinematics.test.mjs)
  # The dashboard's state store alone (web/js/store.js): explicit updates, frozen snapshots.
  add_test(NAME browser_store
           COMMAND ${NODE_EXECUTABLE} --test ${CMAKE_CURRENT_SOURCE_DIR}/store.test.mjs)
  # The whole page: screenshots of its main states land in artefacts/ of this build folder.
  add_test(NAME browser_dashboard
           COMMAND ${NODE_EXECUTABLE} --test --test-reporter=spec ${CMAKE_CURRENT_SOURCE_DIR}/dashboard.test.mjs)
  # The page when the trial log's disk runs short (a tmpfs it fills; root, else skipped).
  add_test(NAME browser_storage
           COMMAND ${NODE_EXECUTABLE} --test --test-reporter=spec ${CMAKE_CURRENT_SOURCE_DIR}/storage.test.mjs)
  # The MCAP export read by @mcap/core, checked against the CSV and @foxglove/schemas (ajv).
  add_test(NAME browser_mcap
           COMMAND ${NODE_EXECUTABLE} --test --test-reporter=spec ${CMAKE_CURRENT_SOURCE_DIR}/mcap.test.mjs)
  set_tests_properties(browser_mcap PROPERTIES LABELS browser TIMEOUT 240 ENVIRONMENT "${browser_env}")
  # /foxglove with @foxglove/ws-protocol's client (no browser): channels, schemas, parameters,
  # a published target, the lease.
  add_test(NAME browser_foxglove
           COMMAND ${NODE_EXECUTABLE} --test --test-reporter=spec ${CMAKE_CURRENT_SOURCE_DIR}/foxglove.test.mjs)
  set_tests_properties(browser_foxglove PROPERTIES LABELS browser TIMEOUT 180 ENVIRONMENT "${browser_env}")
  set_tests_properties(browser_storage PROPERTIES LABELS "browser;faults" TIMEOUT 180 ENVIRONMENT "${browser_env}")
  set_tests_properties(browser_kinematics PROPERTIES LABELS browser TIMEOUT 60)
  set_tests_properties(browser_store PROPERTIES LABELS browser TIMEOUT 60)
  set_tests_properties(browser_dashboard PROPERTIES LABELS browser TIMEOUT 480 ENVIRONMENT "${browser_env}")
else()
  # Not skipped in silence: without Node.js the dashboard is untested, and that is a failure.
  add_test(NAME browser_dashboard
           COMMAND sh -c "echo 'browser_dashboard: node not found; run scripts/setup.sh' >&2; exit 1")
  set_tests_properties(browser_dashboard PROPERTIES LABELS browser)
endif()
