# The generic FMU binary (one for every robot; the robot comes from resources/robot.txt)
# and the prebuilt IRB 6620 FMU shipped with the package.
execute_process(
  COMMAND "${Python_EXECUTABLE}" -c "import fmpy, os; print(os.path.dirname(fmpy.__file__))"
  OUTPUT_VARIABLE FMPY_DIR OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE FMPY_RC)
if(NOT FMPY_RC EQUAL 0 OR NOT EXISTS "${FMPY_DIR}/c-code/fmi2Functions.h")
  message(FATAL_ERROR "FMI 2 headers not found: fmpy (a build requirement) must be importable")
endif()

add_library(soacosim_robot SHARED cpp/fmi2.cpp cpp/model.cpp)
set_target_properties(soacosim_robot PROPERTIES PREFIX "" OUTPUT_NAME "soacosim_robot"
                      CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)
target_include_directories(soacosim_robot PRIVATE cpp "${FMPY_DIR}/c-code")
target_link_libraries(soacosim_robot PRIVATE soa_core)
target_compile_options(soacosim_robot PRIVATE -O3)
# Loadable by any FMI tool: no libstdc++/libgcc of ours leaks, only fmi2* is exported.
target_link_options(soacosim_robot PRIVATE -static-libstdc++ -static-libgcc
                    "-Wl,--version-script=${CMAKE_CURRENT_SOURCE_DIR}/cpp/exports.map"
                    -Wl,--no-undefined -Wl,--gc-sections "$<$<CONFIG:Release>:-s>")
set_property(TARGET soacosim_robot APPEND PROPERTY LINK_DEPENDS
             "${CMAKE_CURRENT_SOURCE_DIR}/cpp/exports.map")
install(TARGETS soacosim_robot LIBRARY DESTINATION fmu/binaries/linux64)

# The FMI 3.0 binary: the same model and core behind the FMI 3.0 layer (cpp/fmi3.cpp).
add_library(soacosim_robot3 SHARED cpp/fmi3.cpp cpp/model.cpp)
set_target_properties(soacosim_robot3 PROPERTIES PREFIX "" OUTPUT_NAME "soacosim_robot"
                      LIBRARY_OUTPUT_DIRECTORY "${CMAKE_CURRENT_BINARY_DIR}/fmi3"
                      CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)
target_include_directories(soacosim_robot3 PRIVATE cpp "${FMPY_DIR}/c-code")
target_link_libraries(soacosim_robot3 PRIVATE soa_core)
target_compile_options(soacosim_robot3 PRIVATE -O3)
target_link_options(soacosim_robot3 PRIVATE -static-libstdc++ -static-libgcc
                    "-Wl,--version-script=${CMAKE_CURRENT_SOURCE_DIR}/cpp/exports.map"
                    -Wl,--no-undefined -Wl,--gc-sections "$<$<CONFIG:Release>:-s>")
set_property(TARGET soacosim_robot3 APPEND PROPERTY LINK_DEPENDS
             "${CMAKE_CURRENT_SOURCE_DIR}/cpp/exports.map")
install(TARGETS soacosim_robot3 LIBRARY DESTINATION fmu/binaries3/x86_64-linux)

# The IRB 6620 FMU, packed by the standard-library generator (the compiled `plant`
# extension is not importable in an isolated build environment).
set(IRB6620_FMU "${CMAKE_CURRENT_BINARY_DIR}/IRB6620.fmu")
add_custom_command(
  OUTPUT "${IRB6620_FMU}"
  COMMAND "${Python_EXECUTABLE}" "${CMAKE_CURRENT_SOURCE_DIR}/generate.py"
          --json "${PROJECT_SOURCE_DIR}/plant/data/irb6620.json"
          --binary "$<TARGET_FILE:soacosim_robot>" --out "${IRB6620_FMU}"
  DEPENDS soacosim_robot generate.py description.py variables.py
          "${PROJECT_SOURCE_DIR}/plant/data/irb6620.json"
  COMMENT "Packing IRB6620.fmu")
add_custom_target(irb6620_fmu ALL DEPENDS "${IRB6620_FMU}")
install(FILES "${IRB6620_FMU}" DESTINATION fmu)

# Its FMI 3.0 twin (fmu.default_fmu(fmi=3)).
set(IRB6620_FMU3 "${CMAKE_CURRENT_BINARY_DIR}/IRB6620_fmi3.fmu")
add_custom_command(
  OUTPUT "${IRB6620_FMU3}"
  COMMAND "${Python_EXECUTABLE}" "${CMAKE_CURRENT_SOURCE_DIR}/generate.py" --fmi 3
          --json "${PROJECT_SOURCE_DIR}/plant/data/irb6620.json"
          --binary "$<TARGET_FILE:soacosim_robot3>" --out "${IRB6620_FMU3}"
  DEPENDS soacosim_robot3 generate.py description.py description3.py variables.py
          "${PROJECT_SOURCE_DIR}/plant/data/irb6620.json"
  COMMENT "Packing IRB6620_fmi3.fmu")
add_custom_target(irb6620_fmu3 ALL DEPENDS "${IRB6620_FMU3}")
install(FILES "${IRB6620_FMU3}" DESTINATION fmu)
