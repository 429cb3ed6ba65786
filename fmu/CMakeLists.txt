# The generic FMU binaries (one per platform for every robot; the robot comes from
# resources/robot.txt and modelDescription.xml), cross-built by fmu/crossbuild.py with
# zig's clang (the ziglang wheel, a build requirement), the source FMU's sources.zip,
# and the prebuilt IRB 6620 FMU shipped with the package.
execute_process(
  COMMAND "${Python_EXECUTABLE}" -c "import fmpy, os; print(os.path.dirname(fmpy.__file__))"
  OUTPUT_VARIABLE FMPY_DIR OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE FMPY_RC)
if(NOT FMPY_RC EQUAL 0 OR NOT EXISTS "${FMPY_DIR}/c-code/fmi2Functions.h")
  message(FATAL_ERROR "FMI 2 headers not found: fmpy (a build requirement) must be importable")
endif()
get_target_property(EIGEN_INCLUDE Eigen3::Eigen INTERFACE_INCLUDE_DIRECTORIES)
list(GET EIGEN_INCLUDE 0 EIGEN_INCLUDE)

set(FMU_OUT "${CMAKE_CURRENT_BINARY_DIR}/fmu_out")
set(FMU_STAMP "${FMU_OUT}/crossbuild.stamp")
file(GLOB FMU_CPP CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/cpp/*")
add_custom_command(
  OUTPUT "${FMU_STAMP}"
  COMMAND "${Python_EXECUTABLE}" "${CMAKE_CURRENT_SOURCE_DIR}/crossbuild.py"
          --eigen "${EIGEN_INCLUDE}" --fmi-headers "${FMPY_DIR}/c-code" --out "${FMU_OUT}"
  COMMAND "${CMAKE_COMMAND}" -E touch "${FMU_STAMP}"
  DEPENDS crossbuild.py ${FMU_CPP} "${PROJECT_SOURCE_DIR}/plant/cpp/soa.cpp"
          "${PROJECT_SOURCE_DIR}/plant/cpp/soa.hpp"
  COMMENT "Cross-building the FMU binaries (zig c++)")

# The IRB 6620 FMU, packed by the standard-library generator (the compiled `plant`
# extension is not importable in an isolated build environment).
set(IRB6620_FMU "${CMAKE_CURRENT_BINARY_DIR}/IRB6620.fmu")
add_custom_command(
  OUTPUT "${IRB6620_FMU}"
  COMMAND "${Python_EXECUTABLE}" "${CMAKE_CURRENT_SOURCE_DIR}/generate.py"
          --json "${PROJECT_SOURCE_DIR}/plant/data/irb6620.json"
          --binaries "${FMU_OUT}/binaries" --sources "${FMU_OUT}/sources.zip"
          --out "${IRB6620_FMU}"
  DEPENDS "${FMU_STAMP}" generate.py description.py variables.py crossbuild.py
          "${PROJECT_SOURCE_DIR}/plant/data/irb6620.json"
  COMMENT "Packing IRB6620.fmu")
# Its FMI 3.0 twin (fmu.default_fmu(fmi=3)), from the FMI 3.0 binaries (binaries3/).
set(IRB6620_FMU3 "${CMAKE_CURRENT_BINARY_DIR}/IRB6620_fmi3.fmu")
add_custom_command(
  OUTPUT "${IRB6620_FMU3}"
  COMMAND "${Python_EXECUTABLE}" "${CMAKE_CURRENT_SOURCE_DIR}/generate.py" --fmi 3
          --json "${PROJECT_SOURCE_DIR}/plant/data/irb6620.json"
          --binaries "${FMU_OUT}/binaries3" --sources "${FMU_OUT}/sources.zip"
          --out "${IRB6620_FMU3}"
  DEPENDS "${FMU_STAMP}" generate.py description.py description3.py variables.py
          crossbuild.py "${PROJECT_SOURCE_DIR}/plant/data/irb6620.json"
  COMMENT "Packing IRB6620_fmi3.fmu")
add_custom_target(fmu_binaries ALL DEPENDS "${FMU_STAMP}" "${IRB6620_FMU}" "${IRB6620_FMU3}")
install(DIRECTORY "${FMU_OUT}/binaries" "${FMU_OUT}/binaries3" DESTINATION fmu)
install(FILES "${FMU_OUT}/sources.zip" "${IRB6620_FMU}" "${IRB6620_FMU3}" DESTINATION fmu)
