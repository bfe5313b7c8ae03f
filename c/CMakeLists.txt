# magfit C core — C99 library, C tests (CTest), benchmark and a shared library for the
# Python parity test. Firmware configuration: float, -O2 (the default here).
cmake_minimum_required(VERSION 3.13)
project(magfit_c C)

option(MAGFIT_USE_DOUBLE "Use double instead of float for magfit_real" OFF)
option(MAGFIT_BUILD_TESTS "Build C tests, benchmark and the test shared library" ON)

if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_C_FLAGS_RELEASE "-O2 -DNDEBUG")
set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)

set(MAGFIT_SOURCES
  magfit/magfit_accumulate.c
  magfit/magfit_linalg.c
  magfit/magfit_solve.c
  magfit/magfit_apply.c
  magfit/magfit_heading.c
  magfit/magfit_gate.c)

set(MAGFIT_WARNINGS -Wall -Wextra -Werror -Wconversion -Wdouble-promotion -Wshadow -pedantic)

add_library(magfit STATIC ${MAGFIT_SOURCES})
target_include_directories(magfit PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/magfit)
target_compile_options(magfit PRIVATE ${MAGFIT_WARNINGS})
if(MAGFIT_USE_DOUBLE)
  target_compile_definitions(magfit PUBLIC MAGFIT_USE_DOUBLE)
endif()
find_library(MATH_LIBRARY m)
if(MATH_LIBRARY)
  target_link_libraries(magfit PUBLIC ${MATH_LIBRARY})
endif()

if(MAGFIT_BUILD_TESTS)
  enable_testing()
  add_executable(magfit_test tests/test_magfit.c)
  target_compile_options(magfit_test PRIVATE ${MAGFIT_WARNINGS})
  target_link_libraries(magfit_test PRIVATE magfit)
  add_test(NAME magfit_test COMMAND magfit_test)

  add_executable(magfit_quickstart examples/quickstart.c)
  target_compile_options(magfit_quickstart PRIVATE ${MAGFIT_WARNINGS})
  target_link_libraries(magfit_quickstart PRIVATE magfit)
  add_test(NAME magfit_quickstart COMMAND magfit_quickstart)

  # The library compiled with -ffast-math, with two tests: NaN/inf rejection
  # (tests/test_fast_math.c, which refuses to build without -ffast-math: the bit-pattern
  # finiteness tests must survive it) and, with GCC, the whole C test suite.
  if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
    add_library(magfit_fast_math STATIC ${MAGFIT_SOURCES})
    target_include_directories(magfit_fast_math PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/magfit)
    target_compile_options(magfit_fast_math PRIVATE ${MAGFIT_WARNINGS} -ffast-math)
    if(MAGFIT_USE_DOUBLE)
      target_compile_definitions(magfit_fast_math PUBLIC MAGFIT_USE_DOUBLE)
    endif()
    if(MATH_LIBRARY)
      target_link_libraries(magfit_fast_math PUBLIC ${MATH_LIBRARY})
    endif()
    add_executable(magfit_test_fast_math tests/test_fast_math.c)
    set(MAGFIT_FAST_MATH_TESTS magfit_test_fast_math)
    if(CMAKE_C_COMPILER_ID STREQUAL "GNU")
      # Clang warns about NAN/INFINITY under -ffast-math; test_magfit.c uses them.
      add_executable(magfit_test_all_fast_math tests/test_magfit.c)
      list(APPEND MAGFIT_FAST_MATH_TESTS magfit_test_all_fast_math)
    endif()
    foreach(target ${MAGFIT_FAST_MATH_TESTS})
      target_compile_options(${target} PRIVATE ${MAGFIT_WARNINGS} -ffast-math)
      target_link_options(${target} PRIVATE -ffast-math)
      target_link_libraries(${target} PRIVATE magfit_fast_math)
      add_test(NAME ${target} COMMAND ${target})
    endforeach()
  endif()

  add_executable(magfit_bench bench/magfit_bench.c)
  target_compile_options(magfit_bench PRIVATE ${MAGFIT_WARNINGS})
  target_link_libraries(magfit_bench PRIVATE magfit)

  # Shared library for tests/c/test_c_core.py (ctypes): the library plus size queries.
  add_library(magfit_ffi SHARED ${MAGFIT_SOURCES} tests/ffi_shim.c)
  target_include_directories(magfit_ffi PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/magfit)
  target_compile_options(magfit_ffi PRIVATE ${MAGFIT_WARNINGS})
  if(MAGFIT_USE_DOUBLE)
    target_compile_definitions(magfit_ffi PRIVATE MAGFIT_USE_DOUBLE)
  endif()
  if(MATH_LIBRARY)
    target_link_libraries(magfit_ffi PRIVATE ${MATH_LIBRARY})
  endif()
endif()
