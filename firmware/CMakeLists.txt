# The limb's firmware core, built for the host: the pty limb (daq-limb), the core as a
# shared library for the Python cross-implementation tests, the C unit tests and the
# sanitizer fuzz. The Cortex-M4F build is arm/build.sh (it needs no CMake).
cmake_minimum_required(VERSION 3.16)
project(daq_firmware C)

set(CMAKE_C_STANDARD 11)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo)
endif()

set(FW_CONTROLLER "${CMAKE_CURRENT_SOURCE_DIR}/controller/default.h" CACHE STRING
    "The controller header from `daq export controller`, or NONE for no firmware-side control")
option(FW_SINGLE_PRECISION "Run the controller in float instead of double" OFF)
option(FW_SANITIZE "Build the unit tests and the fuzz driver with AddressSanitizer and UBSan" ON)

set(WARNINGS -Wall -Wextra -Wpedantic -Wshadow -Wconversion -Wsign-conversion
    -Wstrict-prototypes -Wmissing-prototypes -Werror)
# No fused multiply-add: the controller's arithmetic is the host's, operation for operation.
set(FLOAT_FLAGS -ffp-contract=off)

set(CORE_SOURCES src/link.c src/control.c src/core.c)
set(GENERATED "${CMAKE_CURRENT_BINARY_DIR}/generated")
set(CORE_DEFINES "")
if(FW_CONTROLLER STREQUAL "NONE")
  list(APPEND CORE_DEFINES FW_NO_CONTROLLER)
else()
  configure_file("${FW_CONTROLLER}" "${GENERATED}/daq_controller.h" COPYONLY)
endif()
if(FW_SINGLE_PRECISION)
  list(APPEND CORE_DEFINES FW_SINGLE_PRECISION)
endif()

function(fw_target name)
  target_include_directories(${name} PRIVATE include "${GENERATED}")
  target_compile_definitions(${name} PRIVATE ${CORE_DEFINES})
  target_compile_options(${name} PRIVATE ${WARNINGS} ${FLOAT_FLAGS})
endfunction()

add_library(daqfw STATIC ${CORE_SOURCES})
fw_target(daqfw)

# For ctypes (tests/test_firmware.py): the same sources, position independent.
add_library(daqfw_shared SHARED ${CORE_SOURCES})
fw_target(daqfw_shared)
set_target_properties(daqfw_shared PROPERTIES OUTPUT_NAME daqfw)

add_executable(daq-limb host/main.c)
fw_target(daq-limb)
target_link_libraries(daq-limb PRIVATE daqfw util)
target_compile_definitions(daq-limb PRIVATE
  FW_SIM_LIMB_SCRIPT="${CMAKE_CURRENT_SOURCE_DIR}/host/sim_limb.py")

set(SANITIZERS "")
if(FW_SANITIZE)
  set(SANITIZERS -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer)
endif()
foreach(test fw_unit_tests fw_fuzz)
  if(test STREQUAL "fw_unit_tests")
    add_executable(${test} tests/test_core.c ${CORE_SOURCES})
  else()
    add_executable(${test} tests/fuzz.c ${CORE_SOURCES})
  endif()
  fw_target(${test})
  target_compile_options(${test} PRIVATE ${SANITIZERS})
  target_link_options(${test} PRIVATE ${SANITIZERS})
endforeach()

enable_testing()
add_test(NAME unit COMMAND fw_unit_tests)
add_test(NAME fuzz COMMAND fw_fuzz 1000000)
